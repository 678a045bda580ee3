"""The reproduction report: every bundled scenario against what the thesis reports.

``cagetrack report`` runs each scenario in process, draws it in the style of the thesis
figures (depth down, planes and pitch in degrees), compares the two options against the
thesis's settings, computes the tracking envelope, and writes ``thesis-reproduction.md``
with its PNGs under ``img/``. The output is deterministic (no timestamps, fixed number
formats, PNGs without metadata) so that regenerating it does not churn git.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cagetrack.app.envelope import (  # noqa: E402
    PRODUCT_PARAMS,
    THESIS_PARAMS,
    EnvelopePoint,
    envelope,
    square_wave_bound_m,
)
from cagetrack.app.simulate import Trace, run_scenario  # noqa: E402
from cagetrack.metrics import TrackingMetrics  # noqa: E402
from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD  # noqa: E402
from cagetrack.scenario import Scenario, list_scenarios, load_scenario, with_params  # noqa: E402

REPORT_NAME = "thesis-reproduction.md"
ENVELOPE_PERIODS_S = (12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0)
#: Option variants compared on each options scenario: (label, ES_ANTIWINDUP, ES_BUMPLESS).
VARIANTS = (("thesis (both off)", 0, 0), ("anti-windup only", 1, 0), ("bumpless only", 0, 1),
            ("both on (product)", 1, 1))
# PNG metadata carries the matplotlib version; drop it so regenerated files are identical.
_PNG_META = {"Software": None}


def tracking_start_index(trace: Trace) -> int:
    """Step at which the error-space tracker took over: the handoff, else 0 (tracking from t=0)."""
    if trace.handoff_s is not None:
        return int(round(trace.handoff_s / trace.scenario.dt_s))
    return 0


def handoff_jump_rad(trace: Trace) -> float:
    """|planes[k] - planes[k-1]| at the takeover step k (planes before t = 0 are 0)."""
    k = tracking_start_index(trace)
    before = trace.planes_rad[k - 1] if k > 0 else 0.0
    return float(abs(trace.planes_rad[k] - before))


def max_planes_step_rad(trace: Trace, before_s: float = 1.0, after_s: float = 2.0) -> float:
    """Largest one-step change of the planes from ``before_s`` before to ``after_s`` after takeover."""
    k = tracking_start_index(trace)
    dt = trace.scenario.dt_s
    planes = np.concatenate([[0.0], trace.planes_rad])  # index shift: planes[-1] = 0
    lo = max(1, k + 1 - int(round(before_s / dt)))
    hi = min(planes.size - 1, k + 1 + int(round(after_s / dt)))
    return float(np.max(np.abs(np.diff(planes[lo - 1:hi + 1]))))


def overshoot_m(trace: Trace) -> float:
    """How far the vehicle went below the cage's deepest point (m, 0 if never)."""
    cage = trace.scenario.cage
    return float(max(0.0, np.max(trace.depth_m) - (cage.mean_m + cage.amplitude_m)))


def _fmt_s(v: float | None) -> str:
    return "never" if v is None else f"{v:.1f} s"


def _fmt_cm(v: float) -> str:
    return f"{v * 100:.2f} cm" if v < 0.995 else f"{v * 100:.0f} cm"


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def plot_trace(trace: Trace, path: Path) -> None:
    """Depth (down) with the cage and the command, planes (deg) with the limits, pitch (deg)."""
    sc = trace.scenario
    t = trace.t_s
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), sharex=True)
    ax = axes[0]
    ax.plot(t, trace.cage_m, "r--", lw=1.2, label="cage (commanded)")
    cmd = trace.command_m
    if np.any(np.isfinite(cmd)) and np.nanmax(np.abs(cmd - trace.cage_m)) > 1e-6:
        ax.plot(t, cmd, ":", color="0.4", lw=1.2, label="controller command")
    ax.plot(t, trace.depth_m, "b-", lw=1.5, label="ARIES depth")
    ax.invert_yaxis()  # depth axis points down, as in the thesis's figures
    ax.set_ylabel("depth (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{sc.name}: {sc.title}", fontsize=9)
    ax = axes[1]
    ax.plot(t, np.degrees(trace.planes_rad), "k-", lw=1.0)
    lim = math.degrees(PLANES_LIMIT_DEFAULT_RAD)
    for s in (lim, -lim):
        ax.axhline(s, color="r", ls="--", lw=0.8)
    ax.set_ylabel("planes (deg)")
    ax.set_ylim(-1.25 * lim, 1.25 * lim)
    ax = axes[2]
    ax.plot(t, np.degrees(trace.pitch_rad), "g-", lw=1.0)
    ax.set_ylabel("pitch (deg)")
    ax.set_xlabel("time (s)")
    if trace.handoff_s is not None:
        for a in axes:
            a.axvline(trace.handoff_s, color="0.6", lw=0.8, ls="-.")
        axes[0].annotate("handoff", (trace.handoff_s, axes[0].get_ylim()[1]), fontsize=8,
                         xytext=(3, -12), textcoords="offset points", color="0.4")
    for a in axes:
        a.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata=_PNG_META)
    plt.close(fig)


@dataclass
class OptionRow:
    """One variant of an options scenario."""

    scenario: str
    variant: str
    jump_rad: float
    max_step_rad: float
    settle_s: float | None
    overshoot_m: float
    metrics: TrackingMetrics


def option_rows(sc: Scenario) -> tuple[list[OptionRow], dict[str, Trace]]:
    """Run ``sc`` with every option variant; rows and the traces by variant label."""
    rows, traces = [], {}
    for label, aw, bl in VARIANTS:
        tr = run_scenario(with_params(sc, ES_ANTIWINDUP=aw, ES_BUMPLESS=bl))
        m = tr.metrics()
        settle = m.settle_after_handoff_s if m.handoff_s is not None else m.settle_s
        rows.append(OptionRow(sc.name, label, handoff_jump_rad(tr), max_planes_step_rad(tr), settle,
                              overshoot_m(tr), m))
        traces[label] = tr
    return rows, traces


def plot_options(pairs: Sequence[tuple[str, dict[str, Trace]]], path: Path, ncols: int = 3) -> None:
    """Thesis settings against the product's: per options scenario, depth above planes."""
    nrows = math.ceil(len(pairs) / ncols)
    fig, axes = plt.subplots(2 * nrows, ncols, figsize=(4.0 * ncols, 3.6 * nrows), squeeze=False)
    lim = math.degrees(PLANES_LIMIT_DEFAULT_RAD)
    for j, (name, traces) in enumerate(pairs):
        off, on = traces[VARIANTS[0][0]], traces[VARIANTS[-1][0]]
        r, c = 2 * (j // ncols), j % ncols
        a0, a1 = axes[r, c], axes[r + 1, c]
        a0.plot(off.t_s, off.cage_m, "r--", lw=1.0, label="cage")
        a0.plot(off.t_s, off.depth_m, color="0.5", lw=1.3, label="thesis (options off)")
        a0.plot(on.t_s, on.depth_m, "b-", lw=1.0, label="product (options on)")
        a0.invert_yaxis()
        a0.set_title(name, fontsize=9)
        a0.tick_params(labelbottom=False)
        a1.plot(off.t_s, np.degrees(off.planes_rad), color="0.5", lw=1.3)
        a1.plot(on.t_s, np.degrees(on.planes_rad), "b-", lw=0.9)
        for s in (lim, -lim):
            a1.axhline(s, color="r", ls="--", lw=0.8)
        a1.set_ylim(-1.25 * lim, 1.25 * lim)
        a1.set_xlabel("time (s)", fontsize=8)
        if c == 0:
            a0.set_ylabel("depth (m)")
            a1.set_ylabel("planes (deg)")
        if off.handoff_s is not None:
            for a in (a0, a1):
                a.axvline(off.handoff_s, color="0.6", lw=0.8, ls="-.")
        for a in (a0, a1):
            a.grid(True, lw=0.3)
    for j in range(len(pairs), nrows * ncols):
        r, c = 2 * (j // ncols), j % ncols
        axes[r, c].axis("off")
        axes[r + 1, c].axis("off")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata=_PNG_META)
    plt.close(fig)


@dataclass
class EnvelopeCurves:
    """The tracking envelope: bound and the four simulated curves, same periods."""

    thesis_zero: list[EnvelopePoint]
    thesis_1cm: list[EnvelopePoint]
    product_zero: list[EnvelopePoint]
    product_1cm: list[EnvelopePoint]

    @property
    def periods_s(self) -> list[float]:
        """The periods, s."""
        return [p.period_s for p in self.thesis_zero]


def compute_envelope(periods_s: Sequence[float] = ENVELOPE_PERIODS_S) -> EnvelopeCurves:
    """Both settings, both criteria (about 4 runs x 10 bisection steps per period)."""
    return EnvelopeCurves(envelope(periods_s, THESIS_PARAMS, "zero"),
                          envelope(periods_s, THESIS_PARAMS, "1cm"),
                          envelope(periods_s, PRODUCT_PARAMS, "zero"),
                          envelope(periods_s, PRODUCT_PARAMS, "1cm"))


def plot_envelope(env: EnvelopeCurves, path: Path) -> None:
    """Amplitude against period: bound, 4/pi limit, simulated curves, the fig14/fig15 points."""
    T = np.array(env.periods_s)
    fine = np.linspace(T[0], T[-1], 200)
    from cagetrack.app.envelope import authority_bound_m

    fig, ax = plt.subplots(figsize=(8.0, 5.0))
    ax.plot(fine, [authority_bound_m(x) for x in fine], "k-", lw=1.8, label="bound 0.4 |G(j 2 pi/T)|")
    ax.plot(fine, [square_wave_bound_m(x) for x in fine], "k:", lw=1.0,
            label="4/pi x bound (planes banging, fundamental only)")
    style = (("thesis_zero", "o-", "C0", "thesis settings, zero error"),
             ("thesis_1cm", "o--", "C0", "thesis settings, RMS < 1 cm"),
             ("product_zero", "s-", "C2", "product (anti-windup), zero error"),
             ("product_1cm", "s--", "C2", "product (anti-windup), RMS < 1 cm"))
    for attr, fmt, color, label in style:
        ax.plot(T, [p.tracked_m for p in getattr(env, attr)], fmt, color=color, ms=4, lw=1.0,
                label=label, mfc="none" if "1cm" in attr else color)
    ax.plot([20.0], [1.0], "rx", ms=10, mew=2, label="Figure 14: 1 m, 20 s (not tracked)")
    ax.plot([30.0], [1.0], "r+", ms=12, mew=2, label="Figure 15: 1 m, 30 s (tracked)")
    ax.set_xlabel("cage period T (s); design period = T")
    ax.set_ylabel("cage amplitude (m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("Tracking envelope of ARIES (planes limit 0.4 rad)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata=_PNG_META)
    plt.close(fig)


def _thesis_table(results: Sequence[tuple[Scenario, Trace]]) -> list[str]:
    lines = ["| scenario | thesis figure | what the thesis reports | handoff | \\|e\\| < 1 cm from "
             "| RMS / peak error, last 40 s | planes saturated |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for sc, tr in results:
        m = tr.metrics()
        settle = _fmt_s(m.settle_s)
        if m.handoff_s is not None and m.settle_s is not None:
            settle += f" ({m.settle_after_handoff_s:.1f} s after the handoff)"
        handoff = _fmt_s(m.handoff_s) if m.handoff_s is not None else "-"
        lines.append(f"| [{sc.name}](#{sc.name}) | {_md_escape(sc.thesis_figure)} "
                     f"| {_md_escape(sc.thesis_reports)} | {handoff} "
                     f"| {settle} | {_fmt_cm(m.rms_last40_m)} / {_fmt_cm(m.peak_last40_m)} "
                     f"| {m.saturated_share * 100:.1f} % |")
    return lines


def _options_table(rows: Sequence[OptionRow]) -> list[str]:
    lines = ["| scenario | variant | planes jump at takeover | max \\|delta planes\\| (-1 s..+2 s) "
             "| \\|e\\| < 1 cm after takeover | below the cage's deepest point | RMS error, last 40 s "
             "| saturated |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r.scenario} | {r.variant} | {math.degrees(r.jump_rad):.2f} deg "
                     f"| {math.degrees(r.max_step_rad):.2f} deg | {_fmt_s(r.settle_s)} "
                     f"| {r.overshoot_m:.2f} m | {_fmt_cm(r.metrics.rms_last40_m)} "
                     f"| {r.metrics.saturated_share * 100:.1f} % |")
    return lines


def _envelope_table(env: EnvelopeCurves) -> list[str]:
    lines = ["| T (s) | bound 0.4\\|G\\| | thesis, zero error | thesis, RMS < 1 cm "
             "| product, zero error | product, RMS < 1 cm | 4/pi x bound |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for a, b, c, d in zip(env.thesis_zero, env.thesis_1cm, env.product_zero, env.product_1cm, strict=True):
        mark = " (fig14)" if a.period_s == 20.0 else " (fig15)" if a.period_s == 30.0 else ""
        lines.append(f"| {a.period_s:g}{mark} | {a.bound_m:.3f} m | {a.tracked_m:.3f} m ({a.ratio:.0%}) "
                     f"| {b.tracked_m:.3f} m | {c.tracked_m:.3f} m ({c.ratio:.0%}) | {d.tracked_m:.3f} m "
                     f"| {square_wave_bound_m(a.period_s):.3f} m |")
    return lines


def _compare(before: float | None, after: float | None, tol: float, lower_is: str = "sooner") -> str:
    """'sooner'/'later'/'the same' (or the given words) for a before -> after change."""
    better, worse = {"sooner": ("sooner", "later"), "smaller": ("smaller", "larger")}[lower_is]
    if before is None and after is None:
        return "never in either"
    if after is None:
        return f"{worse} (never)"
    if before is None:
        return better
    if abs(after - before) <= tol:
        return "about the same"
    return better if after < before else worse


def _options_findings(rows: Sequence[OptionRow]) -> list[str]:
    """One measured sentence per options scenario and option; wording follows the numbers."""
    by = {(r.scenario, r.variant): r for r in rows}
    off, aw, bl, _both = (v[0] for v in VARIANTS)
    out = []
    for name in dict.fromkeys(r.scenario for r in rows):
        a, w, b = by[(name, off)], by[(name, aw)], by[(name, bl)]
        out.append(
            f"- **{name}**: bumpless: planes jump at takeover {math.degrees(a.jump_rad):.2f} -> "
            f"{math.degrees(b.jump_rad):.2f} deg, zero error {_fmt_s(a.settle_s)} -> {_fmt_s(b.settle_s)} "
            f"({_compare(a.settle_s, b.settle_s, 0.5)}). Anti-windup: zero error {_fmt_s(a.settle_s)} -> "
            f"{_fmt_s(w.settle_s)} ({_compare(a.settle_s, w.settle_s, 0.5)}), below the cage's deepest "
            f"point {a.overshoot_m:.2f} -> {w.overshoot_m:.2f} m "
            f"({_compare(a.overshoot_m, w.overshoot_m, 0.01, 'smaller')}), RMS error over the last 40 s "
            f"{_fmt_cm(a.metrics.rms_last40_m)} -> {_fmt_cm(w.metrics.rms_last40_m)}, saturated "
            f"{a.metrics.saturated_share * 100:.1f} -> {w.metrics.saturated_share * 100:.1f} %.")
    return out


def build_report(out_dir: Path, with_envelope: bool = True,
                 progress: Callable[[str], None] | None = None,
                 envelope_periods_s: Sequence[float] = ENVELOPE_PERIODS_S) -> Path:
    """Run everything and write ``out_dir/thesis-reproduction.md`` and ``out_dir/img/*.png``.

    Returns the path of the markdown file.
    """
    say = progress or (lambda _msg: None)
    out_dir = Path(out_dir)
    img = out_dir / "img"
    img.mkdir(parents=True, exist_ok=True)
    results: list[tuple[Scenario, Trace]] = []
    for path in list_scenarios():
        sc = load_scenario(path)
        if sc.controller != "thesis":  # the at-sea scenarios fly the product: docs/at-sea.md reports them
            continue
        say(f"running {sc.name}")
        tr = run_scenario(sc)
        plot_trace(tr, img / f"{sc.name}.png")
        results.append((sc, tr))
    thesis = [(s, t) for s, t in results if not s.name.startswith("options-")]
    options = [(s, t) for s, t in results if s.name.startswith("options-")]

    rows: list[OptionRow] = []
    pairs: list[tuple[str, dict[str, Trace]]] = []
    for sc, _tr in options:
        say(f"comparing the options on {sc.name}")
        r, traces = option_rows(sc)
        rows.extend(r)
        pairs.append((sc.name, traces))
    if pairs:
        plot_options(pairs, img / "options.png")

    env = None
    if with_envelope:
        say(f"tracking envelope over {len(envelope_periods_s)} periods (bisection)")
        env = compute_envelope(envelope_periods_s)
        plot_envelope(env, img / "envelope.png")

    md = ["# Thesis reproduction",
          "",
          "Generated by `cagetrack report` (`./run.sh report`) from the bundled scenarios; do not edit by "
          "hand. Every run is the in-process simulation (linear plant of eq 51/52, ZOH at 8 Hz, no sensor "
          "noise unless the scenario asks). Error = vehicle depth - cage depth; \"\\|e\\| < 1 cm from\" is "
          "the time from which the error stays under 1 cm to the end of the run.",
          "",
          "## The thesis's scenarios",
          "",
          "The `fig*` and `sea-trial` scenarios fly the thesis's exact controller (`[control] controller = "
          "\"thesis\"`: both improvements off, `ES_ANTIWINDUP = 0`, `ES_BUMPLESS = 0`, and none of the at-sea "
          "capabilities of [at-sea.md](at-sea.md)): they are the thesis's experiment. The `options-*` scenarios fly "
          "the thesis's error-space tracker with both improvements on (`controller = \"thesis\"` and the two "
          "options set in `[params]`) and are not in the thesis.",
          "",
          *_thesis_table(thesis + options),
          ""]
    for sc, _tr in thesis + options:
        md += [f"### {sc.name}", "", f"{_md_escape(sc.title)}. Thesis: {_md_escape(sc.thesis_figure)}.", "",
               f"![{sc.name}](img/{sc.name}.png)", ""]

    if rows:
        md += ["## What the options gain",
               "",
               "Each `options-*` scenario is run four times: the thesis's settings, each option alone, and "
               "both (the product). *Takeover* is the handoff of a mission, or t = 0 when tracking starts "
               "at once (the planes before t = 0 count as 0). Anti-windup (`ES_ANTIWINDUP`) drives the "
               "compensator back by the command the planes could not deliver (back-calculation, double "
               "pole at `ES_AW_RATE` = 0.4 rad/s); bumpless (`ES_BUMPLESS`) starts the compensator so the "
               "first planes command equals the last one applied, and does nothing at a cold start.",
               "",
               *_options_findings(rows),
               "",
               *_options_table(rows),
               "",
               "![options](img/options.png)",
               "",
               "Reading the table: the thesis's gate holds the compensator at zero while \\|e\\| > 1 m, so "
               "no compensator option can change a run until the vehicle is within 1 m of the cage (the "
               "mean-depth overshoot from the surface happens before that); bumpless only matters when the "
               "takeover happens with a sizeable error, which the 40 s sea-trial handoff avoids by design.",
               ""]

    if env is not None:
        md += ["## Tracking envelope",
               "",
               "Largest cage amplitude tracked at each period T, the design's internal model set to T. "
               "Bound: 0.4 rad x \\|G(j 2 pi / T)\\|, G the planes-to-depth transfer function of eq 51/52; "
               "no controller can track above it with zero error (zero error means the planes are the "
               "sinusoid A / \\|G\\|). Simulated: bisection on the amplitude (0.5 % of the bound), each run "
               "starting at rest on the cage's mean with the cage at its mean, judged over the last "
               "max(40 s, T) of a 160 s + 3 x window run. *Zero error*: no saturated step in that window "
               "and RMS < 1 cm. *RMS < 1 cm*: saturation allowed; planes banging between the limits have a "
               "fundamental of up to 4/pi x 0.4 rad and the plant filters the harmonics, so this can "
               "exceed the linear bound (never the dotted 4/pi curve, up to the 1 cm allowance). "
               "Code: `cagetrack/app/envelope.py`.",
               "",
               *_envelope_table(env),
               "",
               "![envelope](img/envelope.png)",
               "",
               "Reading the envelope: up to about 20 s the designs reach the bound itself: there the "
               "planes' authority is the limit, and the thesis's Figure 14 (1 m at 20 s) lies just beyond "
               "it, Figure 15 (1 m at 30 s) well inside. At longer periods the simulated amplitude falls "
               "to about two thirds of the bound: starting from rest while the cage already moves at "
               "A x 2 pi / T, the error passes the 1 m gate and the loop settles into a saturated limit "
               "cycle instead of tracking (it persists however long the run; a wider gate makes it worse, "
               "as checked at 40 s and 60 s with a 10 m gate). Anti-windup lifts the curve between 22 s "
               "and 40 s. A start that is not at rest (e.g. after a handoff on a moving cage) or a ramped "
               "amplitude would reach further; that is not measured here.",
               ""]
    path = out_dir / REPORT_NAME
    path.write_text("\n".join(md))
    return path
