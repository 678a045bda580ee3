"""The cage a few seconds ahead: an autoregressive model fitted online to the relayed cage readings.

Wave prediction over a few seconds is classically done with an AR model of the recent record (the sea's
spectrum is narrow-band: a short linear recursion of the past carries its phase forward). Here the record is
the relayed cage readings, each at its own stamp, on a uniform grid of :data:`GRID_DT_S` (a lost reading
bridged linearly by its neighbours; a reading far outside the record refused). The record is the readings, not
the cage estimator's filtered depth: after a model switch that filter's gate refused a fast wave group's readings
and its own extrapolation went into the record, which the AR then predicted 40 cm off. The AR(p) of the record,
with a constant, is fitted by ridge-regularised least squares every ``every_s`` over the last ``window_s``, and
the cage at any instant up to a few seconds past the newest reading is its recursion, interpolated linearly
between grid points. Pure: no I/O, no clock; the same readings give the same prediction to the last bit.

Measured (``tests/vehicle_agent/estimators/test_cage_predictor.py``, ``benchmarks/bench_at_sea.py --cases budget``;
JONSWAP Hs 0.5 m, clean 8 Hz readings, the defaults, error RMS as a share of the heave sd): 1 s past the newest
reading 1.1 % at Tp 15 s and 0.7 % at Tp 20 s, 2 s 5.8 % and 3.4 %, 3 s 15 % and 10 %; the single oscillator
at the true peak carried forward makes about 24 % and 47 % 1 and 2 s ahead. With 0.7 s latency and 30 % of the
readings lost, 1 s past now (1.7 s past the newest reading) about 6 %. A 0.5 m sine within 1 mm 3 s ahead.
"""

from __future__ import annotations

import math

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite

#: The record's grid (s): two control steps. A 3.75 s component (the JONSWAP band's top at Tp 15 s) has 15
#: points a period, and the recursion needs fewer steps (and a better-conditioned fit) than at 8 Hz.
GRID_DT_S = 0.25
#: The fitted AR's predicted deviation from the record's mean is clipped to this many times the record's largest:
#: an ill-fitted recursion (a record with a jump in it) cannot ask the planes for a cage the record never had.
PREDICTION_CLIP = 1.5
#: A reading further from the fitted record's mean than GATE_SPREAD times the record's largest deviation plus
#: GATE_FLOOR_M is refused (a garbage reading within the depth limits must not stay in the record for a window);
#: REINIT_AFTER refusals in a row start the record afresh (the cage's mean really moved).
GATE_SPREAD = 3.0
GATE_FLOOR_M = 0.3
REINIT_AFTER = 5
#: Relative ridge on the normal equations (times their mean diagonal): a clean sine's embedding has rank 2, and
#: the least-squares solution must still be unique and well conditioned.
RIDGE = 1e-6


class CagePredictor:
    """An AR(p) predictor of the cage's depth on a uniform grid of its filtered history.

    Feed it with :meth:`record` after each cage reading the cage estimator used (it samples the filter at the
    grid instants up to the reading's stamp), call :meth:`poll` every control step (it refits when due) and
    ask :meth:`predict` for the cage at the instants the law needs.

    Parameters
    ----------
    order : int
        p, the AR's order (grid samples the recursion looks back), >= 2. Default 60 (15 s).
    window_s : float
        The record fitted (s), default 180; at most this much of the grid is kept.
    every_s : float
        Refit interval (s), default 2.
    min_record_s : float
        The first fit waits for this much record (s), default 30, and at least 4 p grid samples.
    max_ahead_s : float
        The furthest past the newest grid sample the recursion is run (s), default 6; beyond it
        :meth:`predict` answers None (the owner falls back on the cage estimator's own model).
    """

    def __init__(self, order: int = 60, window_s: float = 180.0, every_s: float = 2.0, min_record_s: float = 30.0,
                 max_ahead_s: float = 6.0) -> None:
        require_finite(window_s=window_s, every_s=every_s, min_record_s=min_record_s, max_ahead_s=max_ahead_s)
        if isinstance(order, bool) or int(order) != order or order < 2:
            raise OutOfRangeError(f"order must be an integer >= 2, got {order!r}")
        if min(window_s, every_s, min_record_s, max_ahead_s) <= 0:
            raise OutOfRangeError("window_s, every_s, min_record_s and max_ahead_s must be positive")
        self.order = int(order)
        self.window_s = float(window_s)
        self.every_s = float(every_s)
        self.min_points = max(4 * self.order, int(math.ceil(min_record_s / GRID_DT_S)))
        if self.min_points > int(window_s / GRID_DT_S):
            raise OutOfRangeError(f"window_s {window_s:g} s is shorter than the record the first fit needs")
        self.capacity = int(round(window_s / GRID_DT_S)) + 1
        self.ahead_steps = int(math.ceil(max_ahead_s / GRID_DT_S))
        self._y = np.empty(self.capacity)
        self._count = 0
        self._head = 0
        #: The grid instant of the newest sample (None before the first).
        self.last_grid_s: float | None = None
        self._last_fit_s: float | None = None
        #: The previous recorded reading: its stamp and the filter's depth there.
        self._prev_stamp_s: float | None = None
        self._prev_m = 0.0
        #: The fitted AR: its intercept (m) and coefficients (newest lag first), shape (p,); the record's mean
        #: and its largest deviation from it (m).
        self.intercept_m = 0.0
        self.coefficients: np.ndarray | None = None
        self.mean_m = 0.0
        self.spread_m = 0.0
        #: The recursion as a matrix: the grid samples 1..ahead_steps past the newest, from the last p (newest
        #: first), shape (ahead_steps, p), and its constant part, shape (ahead_steps,).
        self._ahead: np.ndarray | None = None
        self._ahead_const = np.zeros(self.ahead_steps)
        self.fits = 0
        #: Readings the gate refused (:data:`GATE_SPREAD`), and those in a row now.
        self.refused = 0
        self._refused_in_a_row = 0
        # The least-squares normal equations of y_t on (1, y_{t-1}, ..., y_{t-p}) over the record, kept up to
        # date sample by sample (a rank-one update in, one out): a fit is then a (p + 1)-square solve, with no
        # large matrix product (whose threaded BLAS costs milliseconds on a loaded two-core machine).
        self._gram = np.zeros((self.order + 1, self.order + 1))
        self._rhs = np.zeros(self.order + 1)
        self._sum = 0.0
        #: Depths are held less this offset (the first sample's), so the sums stay of the heave's size.
        self.offset_m = 0.0

    @property
    def ready(self) -> bool:
        """Whether a fit is held (:meth:`predict` may answer)."""
        return self._ahead is not None

    def history(self, last: int | None = None) -> np.ndarray:
        """The grid record (its ``last`` newest samples) less :attr:`offset_m`, oldest first, shape (M,)."""
        n = self._count if last is None else min(last, self._count)
        start = (self._head - n) % self.capacity
        if start + n <= self.capacity:
            return self._y[start:start + n].copy()
        return np.concatenate([self._y[start:], self._y[:self._head]])

    def reset(self) -> None:
        """Forget the record and the fit."""
        self._count = self._head = 0
        self.last_grid_s = None
        self._prev_stamp_s = None
        self._last_fit_s = None
        self.coefficients = None
        self._ahead = None
        self._gram[:] = 0.0
        self._rhs[:] = 0.0
        self._sum = 0.0

    def record(self, depth_m: float, stamp_s: float) -> int:
        """Take the cage filter's depth at a reading's stamp; fill the grid instants up to it not yet sampled.

        A grid instant between two recorded stamps is their linear interpolation (a lost reading is bridged by
        its neighbours; 0.125 s either side of a 20 s sea, a tenth of a per cent of its heave). Readings stamped
        no later than the previous one are ignored.

        Parameters
        ----------
        depth_m : float
            The filter's depth at ``stamp_s`` (``CageEstimator.depth_at(stamp_s)``), after the reading stamped
            ``stamp_s`` was applied: the reading, weighed against its noise.
        stamp_s : float
            The reading's stamp.

        Returns
        -------
        int
            Grid samples added. A gap longer than the window starts the record afresh.
        """
        require_finite(depth_m=depth_m, stamp_s=stamp_s)
        if self._ahead is not None and abs(depth_m - self.mean_m) > GATE_SPREAD * self.spread_m + GATE_FLOOR_M:
            self.refused += 1
            self._refused_in_a_row += 1
            if self._refused_in_a_row < REINIT_AFTER:
                return 0
            self.reset()
        self._refused_in_a_row = 0
        if self.last_grid_s is None or self._prev_stamp_s is None:
            first = math.ceil(stamp_s / GRID_DT_S - 1e-9) * GRID_DT_S
            self.offset_m = float(depth_m)
            self._prev_stamp_s, self._prev_m = float(stamp_s), float(depth_m)
            if first > stamp_s + 1e-9:  # the first grid instant comes with the next reading
                self.last_grid_s = first - GRID_DT_S
                return 0
            self._push(float(depth_m))
            self.last_grid_s = first
            return 1
        if stamp_s <= self._prev_stamp_s:
            return 0
        if stamp_s - self.last_grid_s > self.window_s:
            self.reset()
            return self.record(depth_m, stamp_s)
        added = 0
        s0, y0 = self._prev_stamp_s, self._prev_m
        while self.last_grid_s + GRID_DT_S <= stamp_s + 1e-9:
            tau = self.last_grid_s + GRID_DT_S
            share = min(1.0, max(0.0, (tau - s0) / (stamp_s - s0)))
            self._push(y0 + share * (float(depth_m) - y0))
            self.last_grid_s = tau
            added += 1
        self._prev_stamp_s, self._prev_m = float(stamp_s), float(depth_m)
        return added

    def _push(self, depth_m: float) -> None:
        y = depth_m - self.offset_m
        p = self.order
        if self._count == self.capacity:  # the oldest sample leaves: so does the oldest row that used it
            old = self._oldest(p + 1)
            row = np.empty(p + 1)
            row[0] = 1.0
            row[1:] = old[-2::-1]
            self._gram -= row[:, None] * row[None, :]  # np.outer's product, without its call
            self._rhs -= row * old[-1]
            self._sum -= float(old[0])
        if self._count >= p:
            row = np.empty(p + 1)
            row[0] = 1.0
            row[1:] = self.history(p)[::-1]
            self._gram += row[:, None] * row[None, :]
            self._rhs += row * y
        self._y[self._head] = y
        self._sum += y
        self._head = (self._head + 1) % self.capacity
        self._count = min(self._count + 1, self.capacity)

    def _oldest(self, n: int) -> np.ndarray:
        """The ``n`` oldest samples held, oldest first, shape (n,)."""
        start = (self._head - self._count) % self.capacity
        idx = (start + np.arange(n)) % self.capacity
        return self._y[idx]

    def poll(self, t_s: float) -> bool:
        """Refit if ``every_s`` has passed since the last fit and the record is long enough; True if refitted."""
        require_finite(t_s=t_s)
        if self._count < self.min_points:
            return False
        if self._last_fit_s is not None and t_s - self._last_fit_s < self.every_s:
            return False
        self._last_fit_s = float(t_s)
        return self.fit()

    def fit(self) -> bool:
        """Fit the AR on the whole record held; False (the previous fit kept) for a still or singular record."""
        p = self.order
        if self._count < self.min_points:
            return False
        y = self.history()
        mean = float(np.mean(y))
        spread = float(np.max(np.abs(y - mean)))
        if not spread > 1e-9:
            return False  # a still cage: nothing to predict beyond the estimator's mean
        gram = self._gram.copy()
        ridge = RIDGE * float(np.trace(gram[1:, 1:])) / p
        gram[np.arange(1, p + 1), np.arange(1, p + 1)] += ridge
        try:
            sol = np.linalg.solve(gram, self._rhs)
        except np.linalg.LinAlgError:
            return False
        if not np.all(np.isfinite(sol)):
            return False
        c, a = float(sol[0]), sol[1:]
        # rows[p - 1 + j] gives sample j past the newest (j <= 0: the record, j lags back is index -j of the
        # newest-first vector); each later one is the AR of the p before it, plus the intercept.
        rows = np.zeros((self.ahead_steps + p, p))
        rows[:p] = np.eye(p)[::-1]
        const = np.zeros(self.ahead_steps + p)
        for i in range(self.ahead_steps):
            rows[p + i] = a @ rows[i:p + i][::-1]
            const[p + i] = c + float(a @ const[i:p + i][::-1])
        self._ahead = rows[p:]
        self._ahead_const = const[p:]
        self.intercept_m = c
        self.coefficients = a
        self.mean_m = mean + self.offset_m
        self.spread_m = spread
        self.fits += 1
        return True

    def predict(self, times_s: np.ndarray) -> np.ndarray | None:
        """The cage's depth at ``times_s`` (shape (N,), ascending), or None when not ready or too far ahead.

        Instants before the newest grid sample are the record itself (interpolated); later ones the AR's
        recursion, its deviation from the mean clipped to :data:`PREDICTION_CLIP` times the record's largest.
        """
        if self._ahead is None or self.last_grid_s is None or self._count < self.order:
            return None
        t = np.asarray(times_s, dtype=float)
        ahead = (float(t[-1]) - self.last_grid_s) / GRID_DT_S
        if ahead > self.ahead_steps:
            return None
        n_ahead = max(1, min(self.ahead_steps, int(math.ceil(ahead)) + 1))
        recent = self.history(self.order)[::-1]  # newest first, less offset_m
        clip = PREDICTION_CLIP * self.spread_m
        mean = self.mean_m - self.offset_m
        future = self._ahead[:n_ahead] @ recent + self._ahead_const[:n_ahead] - mean
        future = np.minimum(np.maximum(future, -clip), clip) + mean  # np.clip's values, without its wrapper
        back = int(min(self.order, max(1.0, math.ceil((self.last_grid_s - float(t[0])) / GRID_DT_S) + 1)))
        values = np.empty(back + n_ahead)
        values[:back] = recent[back - 1::-1]
        values[back:] = future
        grid = self.last_grid_s + GRID_DT_S * np.arange(-back + 1, n_ahead + 1)
        return np.asarray(np.interp(t, grid, values + self.offset_m))
