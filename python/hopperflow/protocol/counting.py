"""The flow's bookkeeping: tracers, the aperture count, the flow criteria and the flow's
records (``flow.csv``, the flow result)."""

from __future__ import annotations

import bisect
import csv
import math

import numpy as np
from numpy.typing import NDArray

from hopperflow.errors import naming
from hopperflow.protocol.build import passages, tracer_band
from hopperflow.protocol.results import STEADY_MIN_COUNT, FloatArray, FlowResult


class FlowCounting:
    """The part of :class:`~hopperflow.protocol.run.HopperRun` that counts the flow and decides
    its criteria (a mixin: it reads the run's scenario, simulation, samples and state)."""

    def tracer(self) -> NDArray[np.int8]:
        """Per grain (id order), 1 for the tracer grains: those in the band
        :func:`tracer_band` (``output.tracer_z_lo`` .. ``tracer_z_hi``) at ``output.tracer_time``
        after the opening. All 0 before they are tagged."""
        if self._tracer is not None:
            return self._tracer
        return np.zeros(self.n, dtype=np.int8)

    def _tag_tracers(self) -> None:
        lo, hi = tracer_band(self.scenario)
        h = self.scenario.geometry.height
        z = np.mod(np.asarray(self.sim.get("x_unwrapped"))[:, 2], h)
        self._tracer = ((z >= lo) & (z < hi)).astype(np.int8)
        self.state.tracer_tagged = True

    def _passages(self) -> FloatArray | None:
        """Per grain (id order) passages through the aperture since the opening (None before)."""
        if self._u0 is None or self.sim is None:
            return None
        zc = -self.scenario.grains.diameter * (1 + self.scenario.grains.polydispersity)
        u = np.asarray(self.sim.get("x_unwrapped"))[:, 2]
        return passages(self._u0, u, zc, self.scenario.geometry.height)

    def _count(self) -> tuple[int, int, float]:
        """(passages, grains through at least once, mass through) since the opening."""
        assert self._u0 is not None and self._mass is not None
        passes = self._passages()
        assert passes is not None
        return int(passes.sum()), int(np.count_nonzero(passes >= 1)), float((passes * self._mass).sum())

    def _count_at(self, t: float) -> tuple[float, float]:
        """(passages, mass) at time t since the opening, interpolated between samples."""
        s = self._samples
        k = bisect.bisect_right(s, t, key=lambda q: q[0])
        if k == 0:
            return float(s[0][1]), s[0][3]
        if k >= len(s):
            return float(s[-1][1]), s[-1][3]
        (t0, n0, _, m0), (t1, n1, _, m1) = s[k - 1], s[k]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        return n0 + f * (n1 - n0), m0 + f * (m1 - m0)

    def _windows(self) -> list[float] | None:
        """Rates of the last ``steady_windows`` windows [grains/tau], newest first, or None."""
        p = self.scenario.protocol
        t = self._samples[-1][0]
        w = p.steady_window
        # The first window after the opening (the start-up transient) is never one of them.
        if t < (p.steady_windows + 1) * w - 1e-9:
            return None
        return [
            (self._count_at(t - k * w)[0] - self._count_at(t - (k + 1) * w)[0]) / w
            for k in range(p.steady_windows)
        ]

    def _steady(self) -> bool:
        rates = self._windows()
        if rates is None:
            return False
        mean = sum(rates) / len(rates)
        p = self.scenario.protocol
        if mean * p.steady_window < STEADY_MIN_COUNT:
            return False
        tol = max(p.steady_tolerance, 2.0 / math.sqrt(mean * p.steady_window))
        return all(abs(r - mean) <= tol * mean for r in rates)

    def _funnel_stats(self) -> tuple[float, float, float]:
        """(grains in the funnel 0 <= z < z_f, contacts per funnel grain, mean normal force of the
        grain-grain contacts whose contact point is in the funnel [mg]) now."""
        g = self.scenario.geometry
        z = np.mod(np.asarray(self.sim.get("x"))[:, 2], g.height)
        n = int(np.count_nonzero(z < g.z_f))
        c = self.sim.contacts()
        zc = np.mod(np.asarray(c["position"]).reshape(-1, 3)[:, 2], g.height)
        inside = zc < g.z_f
        nc = int(np.count_nonzero(inside))
        f = float(np.mean(np.asarray(c["fnorm"])[inside])) if nc else 0.0
        return float(n), (2.0 * nc / n if n else 0.0), f

    def _stationary(self) -> bool:
        """The "stationary" criterion (see the module doc): steady, and the funnel's grain count,
        contacts per grain and mean contact force stationary over the same windows."""
        if not self._steady():
            return False
        p = self.scenario.protocol
        w = p.steady_window
        t = self._samples[-1][0]
        arr = np.asarray(self._funnel, dtype=np.float64).reshape(-1, 4)
        for col in (1, 2, 3):
            means, ses = [], []
            for k in range(p.steady_windows):
                lo, hi = t - (k + 1) * w, t - k * w
                vals = arr[(arr[:, 0] > lo + 1e-9) & (arr[:, 0] <= hi + 1e-9), col]
                if len(vals) < 2:
                    return False
                means.append(float(vals.mean()))
                ses.append(float(vals.std(ddof=1)) / math.sqrt(len(vals)))
            mean = sum(means) / len(means)
            if not mean > 0:
                return False
            allowed = max(p.steady_tolerance * mean, 2.0 * math.sqrt(2.0) * max(ses))
            if max(means) - min(means) > allowed:
                return False
        return True

    def _recent_rate(self) -> float | None:
        if len(self._samples) < 2:
            return None
        t = self._samples[-1][0]
        span = min(t, self.scenario.protocol.steady_window)
        if span <= 0:
            return None
        return (self._samples[-1][1] - self._count_at(t - span)[0]) / span

    def _flow_remaining(self, t: float, n_through: int, n_cycled: int, n_total: int) -> float | None:
        p = self.scenario.protocol
        left = p.run_time - t
        if self.state.criterion_time is not None:
            return max(0.0, min(left, self.state.criterion_time + p.measure_time - t))
        rate = self._recent_rate()
        need = 0.0
        if p.flow_criterion in ("cycled", "both"):
            if rate is None or rate <= 0:
                return left
            # plug-flow estimate (N passages), then the rate at which grains newly cycle
            need = max(need, (n_total - min(n_through, n_total)) / rate)
            span = min(t, p.steady_window)
            k = bisect.bisect_right(self._samples, t - span, key=lambda q: q[0])
            earlier = self._samples[max(0, k - 1)]
            new_rate = (n_cycled - earlier[2]) / max(t - earlier[0], 1e-12)
            if n_through >= n_total and new_rate > 0:
                need = max(need, (n_total - n_cycled) / new_rate)
        if p.flow_criterion in ("steady", "both", "stationary"):
            need = max(need, (p.steady_windows + 1) * p.steady_window - t)
        return max(0.0, min(left, need + p.measure_time))

    def _flow_result(self, stop: str) -> FlowResult:
        p = self.scenario.protocol
        assert self.state.open_time is not None
        t_end = self._samples[-1][0]
        n_through, n_cycled = self._samples[-1][1], self._samples[-1][2]
        ct = self.state.criterion_time
        if stop == "jammed":
            jt = self.state.last_passage if self.state.last_passage is not None else 0.0
            a, b = 0.0, jt
        elif ct is not None and p.measure_time > 0:
            a, b = ct, t_end
        else:
            b = t_end
            a = max(0.0, b - p.steady_windows * p.steady_window)
        if b > a:
            n_a, m_a = self._count_at(a)
            n_b, m_b = self._count_at(b)
            rate, mrate = (n_b - n_a) / (b - a), (m_b - m_a) / (b - a)
        else:
            rate, mrate = 0.0, 0.0
        return FlowResult(
            r_f=float(self.state.r_f if self.state.r_f is not None else self.scenario.geometry.r_f),
            criterion=p.flow_criterion,
            criterion_met=ct is not None,
            criterion_time=ct,
            jammed=stop == "jammed",
            jam_time=(self.state.last_passage or 0.0) if stop == "jammed" else None,
            stop_reason=stop,
            n_through=n_through,
            n_cycled=n_cycled,
            flow_rate=rate,
            mass_flow_rate=mrate,
            rate_interval=(a, b),
            duration=t_end,
            wall_s=self.state.wall_s.get("flow", 0.0),
            events=dict(self.state.events),
            cpu_s=self.state.cpu_s.get("flow", 0.0),
            threads=int(self.sim.threads),
            thread_s=self.state.thread_s.get("flow", 0.0),
        )

    def _write_flow_csv(self, header_only: bool = False) -> None:
        """Append the newest sample to flow.csv; write it anew with every sample when it is new,
        at the opening (``header_only``: the header and the opening's sample) and at the first
        write of a resumed run (so the rows written after its checkpoint go)."""
        assert self.folder is not None
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / "flow.csv"
        rows = self._samples[-1:]
        with naming(path):
            if header_only or not path.exists() or self._csv_fresh:
                self._csv_fresh = False
                with open(path, "w", newline="") as f:
                    csv.writer(f).writerow(["t_since_open", "n_through", "n_cycled", "mass_through"])
                rows = self._samples
            with open(path, "a", newline="") as f:
                w = csv.writer(f)
                for t, n, c, m in rows:
                    w.writerow([f"{t:.6g}", n, c, f"{m:.6g}"])
