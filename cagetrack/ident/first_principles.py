"""First-principles plane and hydrostatic coefficients (eq 44-47); pure, no I/O."""

from __future__ import annotations

from cagetrack.errors import OutOfRangeError, require_finite


def plane_lift_N_per_rad(rho_kg_m3: float, U_m_s: float, fin_area_m2: float,
                         lift_slope_per_rad: float) -> float:
    """Lift of one plane per radian, ``Z_1plane = 1/2 rho U^2 A_fin C_L`` (eq 44), N/rad."""
    require_finite(rho_kg_m3=rho_kg_m3, U_m_s=U_m_s, fin_area_m2=fin_area_m2,
                   lift_slope_per_rad=lift_slope_per_rad)
    if rho_kg_m3 <= 0 or fin_area_m2 <= 0 or lift_slope_per_rad <= 0:
        raise OutOfRangeError("rho, fin area and lift slope must be positive")
    return 0.5 * rho_kg_m3 * U_m_s**2 * fin_area_m2 * lift_slope_per_rad


def zdpl_first_principles(rho_kg_m3: float, U_m_s: float, fin_area_m2: float, lift_slope_per_rad: float,
                          bow_effectiveness: float = 0.8) -> float:
    """Heave force of the planes per radian (eq 45), N/rad.

    Two stern and two bow planes move in opposite directions, the bow ones
    ``bow_effectiveness`` as effective: ``Zdpl = 2 Z1 - 2 (0.8 Z1) = 0.4 Z1``.
    """
    require_finite(bow_effectiveness=bow_effectiveness)
    z1 = plane_lift_N_per_rad(rho_kg_m3, U_m_s, fin_area_m2, lift_slope_per_rad)
    return 2.0 * z1 - 2.0 * bow_effectiveness * z1


def mdpl_first_principles(rho_kg_m3: float, U_m_s: float, fin_area_m2: float, lift_slope_per_rad: float,
                          arm_m: float, bow_effectiveness: float = 0.8) -> float:
    """Pitch moment of the planes per radian, magnitude (eq 47), N m/rad.

    ``M_1plane = Z_1plane L`` with ``L`` the fin's distance from the centre of rotation;
    bow and stern moments add: ``Mdpl = 2 M1 + 2 (0.8 M1) = 3.6 M1``. The sign in the model
    (ARIES: negative) follows the planes' sign convention and is the caller's to apply.
    """
    require_finite(arm_m=arm_m)
    if arm_m <= 0:
        raise OutOfRangeError(f"arm_m must be positive, got {arm_m}")
    m1 = plane_lift_N_per_rad(rho_kg_m3, U_m_s, fin_area_m2, lift_slope_per_rad) * arm_m
    return 2.0 * m1 + 2.0 * bow_effectiveness * m1


def mtheta_first_principles(mass_kg: float, zG_m: float, zB_m: float = 0.0, g_m_s2: float = 9.81) -> float:
    """Hydrostatic pitch stiffness ``Mtheta = zB B - zG W`` for a neutrally buoyant body, N m.

    ``zG_m`` is the centre of gravity's distance below the body centre, as a negative
    number when the thesis writes "0.5 in below" (``-0.5 in * 0.026 m/in``): ARIES -28.3.
    """
    require_finite(mass_kg=mass_kg, zG_m=zG_m, zB_m=zB_m, g_m_s2=g_m_s2)
    weight = mass_kg * g_m_s2
    return zB_m * weight + zG_m * weight
