"""The pieces a performance is made of, each with its derivatives at any time:
holds, kernel plans, degraded plans, quintic transitions, decelerations and
rest-to-rest moves."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._interp import interp_rows
from .._validate import FloatArray


def _alpha(x: float) -> tuple[float, float, float]:
    """Quintic blend (Eq. 17) and its first two derivatives at x in [0, 1]."""
    return (
        x * x * x * (10.0 - 15.0 * x + 6.0 * x * x),
        30.0 * x * x * (1.0 - x) * (1.0 - x),
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


def _alpha_many(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    return (
        x**3 * (10.0 - 15.0 * x + 6.0 * x * x),
        30.0 * x * x * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


class Hold:
    def __init__(self, q: FloatArray) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.zero = np.zeros_like(self.q)
        self.end = math.inf

    def at(self, t: float, nu: int) -> FloatArray:
        return self.q if nu == 0 else self.zero

    def many(self, t: FloatArray, nu: int) -> FloatArray:
        return np.repeat((self.q if nu == 0 else self.zero)[None, :], t.size, axis=0)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return [self.many(t, k) for k in range(orders)]


class PlanPiece:
    """A kernel result over [start, end]. ``shift`` [beats]: motion beat =
    hierarchy beat + shift (a looped take reuses the hierarchy's periods)."""

    def __init__(self, scaled: Any, start: float, end: float, shift: int = 0) -> None:
        self.s = scaled
        self.start = start
        self.end = end
        self.shift = shift
        self.times = np.zeros(0)  # target times [s] of motion beats 0, 1, ...
        self._buf = np.zeros(1)

    def at(self, t: float, nu: int) -> FloatArray:
        buf = self._buf
        buf[0] = t
        return self.s.evaluate(buf, nu)[0]

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return list(self.s.evaluate_orders(np.ascontiguousarray(t, dtype=float), orders))


class Squeezed:
    """``c + beta (theta - c)`` per joint of a plan: the motion drawn toward the
    centre pose ``c``; velocity and acceleration scale by ``beta`` exactly, and
    positions stay in any range that holds ``c`` and the bounds of the
    original scaled toward ``c``."""

    def __init__(self, plan: Any, c: FloatArray, beta: FloatArray, fade: bool = False) -> None:
        self.plan = plan
        self.s, self.start, self.end, self.shift = plan.s, plan.start, plan.end, plan.shift
        self.times = plan.times
        self.c, self.beta, self.fade = c, beta, fade
        self.offset = (1.0 - beta) * c

    def at(self, t: float, nu: int) -> FloatArray:
        g = self.plan.at(t, nu) * self.beta
        return g + self.offset if nu == 0 else g

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        g = self.plan.upto(t, orders)
        out = [x * self.beta for x in g]
        out[0] += self.offset
        return out


class Blend:
    """``old + alpha((t - t0) / d) (new - old)``: C2 into and out of the transition."""

    def __init__(self, old: Any, new: Any, t0: float, d: float) -> None:
        while isinstance(old, Blend) and old.t1 <= t0:
            old = old.new  # a finished transition is its new piece: keeps the nesting shallow
        self.old, self.new, self.t0, self.d = old, new, t0, d
        self.t1 = t0 + d
        self.end = new.end

    def _combine(self, x: Any, old: list[Any], new: list[Any], nu: int) -> Any:
        a0, a1, a2 = _alpha_many(x) if isinstance(x, np.ndarray) else _alpha(x)
        if isinstance(x, np.ndarray):
            a0, a1, a2 = a0[:, None], a1[:, None], a2[:, None]
        d = self.d
        q = new[0] - old[0]
        if nu == 0:
            return old[0] + a0 * q
        v = new[1] - old[1]
        if nu == 1:
            return old[1] + a0 * v + (a1 / d) * q
        return old[2] + a0 * (new[2] - old[2]) + (2.0 * a1 / d) * v + (a2 / (d * d)) * q

    def at(self, t: float, nu: int) -> FloatArray:
        if t >= self.t1:
            return self.new.at(t, nu)
        x = max(0.0, (t - self.t0) / self.d)
        old = [self.old.at(t, k) for k in range(nu + 1)]
        new = [self.new.at(t, k) for k in range(nu + 1)]
        return self._combine(x, old, new, nu)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        inside = t < self.t1
        if not inside.any():
            return self.new.upto(t, orders)
        ti = t[inside]
        x = np.clip((ti - self.t0) / self.d, 0.0, 1.0)
        old = self.old.upto(ti, orders)
        new = self.new.upto(ti, orders)
        if inside.all():
            return [self._combine(x, old, new, k) for k in range(orders)]
        after = self.new.upto(t[~inside], orders)
        out = []
        for k in range(orders):
            o = np.empty((t.size, old[0].shape[1]))
            o[inside] = self._combine(x, old, new, k)
            o[~inside] = after[k]
            out.append(o)
        return out


class OnGrid:
    """The derivatives of two pieces on the grid ``t0 + h k``, evaluated only
    as far as asked for."""

    def __init__(self, a: Any, b: Any, t0: float, h: float, orders: int) -> None:
        self.a, self.b, self.t0, self.h, self.orders = a, b, t0, h, orders
        self.t = np.zeros(0)
        self.ga: list[FloatArray] = []
        self.gb: list[FloatArray] = []

    def first(self, k: int) -> tuple[FloatArray, list[FloatArray], list[FloatArray]]:
        """The first ``k`` grid times and both pieces' derivatives there."""
        n = self.t.size
        if k > n:
            more = self.t0 + self.h * np.arange(n, k)
            ga, gb = self.a.upto(more, self.orders), self.b.upto(more, self.orders)
            if n:
                ga = [np.concatenate([x, y]) for x, y in zip(self.ga, ga, strict=True)]
                gb = [np.concatenate([x, y]) for x, y in zip(self.gb, gb, strict=True)]
            self.t = np.concatenate([self.t, more])
            self.ga, self.gb = ga, gb
        return self.t[:k], [g[:k] for g in self.ga], [g[:k] for g in self.gb]


class Decel:
    """``src(sigma(t))`` with the clock rate ``sigma'`` falling from 1 to 0 by a
    quintic over ``d``: velocities only shrink; the motion halts at
    ``src(t0 + d / 2)``."""

    def __init__(self, src: Any, t0: float, d: float) -> None:
        self.src, self.t0, self.d = src, t0, d
        self.end = math.inf
        self.halt = t0 + 0.5 * d

    def _clock(self, x: Any) -> tuple[Any, Any, Any]:
        a0, a1, _ = _alpha_many(np.asarray(x, dtype=float))
        area = x**4 * 2.5 - 3.0 * x**5 + x**6  # integral of alpha from 0 to x
        return self.t0 + self.d * (x - area), 1.0 - a0, -a1 / self.d

    def at(self, t: float, nu: int) -> FloatArray:
        return self.upto(np.array([t]), nu + 1)[nu][0]

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        x = np.clip((t - self.t0) / self.d, 0.0, 1.0)
        sig, s1, s2 = self._clock(x)
        sig = np.where(t < self.t0, t, sig)
        src = self.src.upto(sig, orders)
        out = [src[0]]
        if orders > 1:
            out.append(src[1] * s1[:, None])
        if orders > 2:
            out.append(src[2] * (s1 * s1)[:, None] + src[1] * s2[:, None])
        return out


class Move:
    """Rest-to-rest quintic from ``q0`` to ``q1`` over ``d``, then held."""

    def __init__(self, q0: FloatArray, q1: FloatArray, t0: float, d: float) -> None:
        self.q0, self.dq, self.t0, self.d = q0, q1 - q0, t0, d
        self.end = math.inf

    def at(self, t: float, nu: int) -> FloatArray:
        return self.many(np.array([t]), nu)[0]

    def many(self, t: FloatArray, nu: int) -> FloatArray:
        x = np.clip((t - self.t0) / self.d, 0.0, 1.0)
        a0, a1, a2 = _alpha_many(x)
        inside = ((x > 0.0) & (x < 1.0))[:, None]
        if nu == 0:
            return self.q0 + a0[:, None] * self.dq
        if nu == 1:
            return np.where(inside, (a1 / self.d)[:, None] * self.dq, 0.0)
        return np.where(inside, (a2 / self.d**2)[:, None] * self.dq, 0.0)

    def upto(self, t: FloatArray, orders: int) -> list[FloatArray]:
        return [self.many(t, k) for k in range(orders)]


def slack(g: FloatArray) -> FloatArray:
    """The possible overshoot between grid points of sampled ``g``: 2 * h^2/8
    * |g''| per point (g'' from second differences; the ends take their
    neighbour's), then the largest over each point and its two neighbours."""
    c = np.empty_like(g)
    np.abs(g[2:] - 2.0 * g[1:-1] + g[:-2], out=c[1:-1])
    c[1:-1] *= 0.25
    c[0], c[-1] = c[1], c[-2]
    out = c.copy()
    np.maximum(out[1:], c[:-1], out=out[1:])
    np.maximum(out[:-1], c[1:], out=out[:-1])
    return out


def looped(
    u: FloatArray, q: FloatArray, kp: FloatArray, lo: float, period: int, passes: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Samples ``(u, q)`` [beats] of a take repeated ``passes`` times every
    ``period`` beats from beat ``lo``, and its keyposes. Each later pass
    starts with one beat that blends the take's continuation past
    ``lo + period`` into its start, ``(1 - alpha) q(r + period) + alpha q(r)``
    with the quintic ``alpha`` (C2: the joins have the take's own derivatives
    up to the second); keyposes inside those beats are dropped."""
    first = u < lo + period - 1e-9
    us, qs = [u[first]], [q[first]]
    body = (u >= lo - 1e-9) & (u < lo + period - 1e-9)
    r = u[body]
    x = np.clip(r - lo, 0.0, 1.0)
    a = _alpha_many(x)[0][:, None]
    join = np.where(
        (x < 1.0)[:, None], (1.0 - a) * interp_rows(r + period, u, q) + a * q[body], q[body]
    )
    kps = [kp[kp < lo + period - 1e-9]]
    later = kp[(kp >= lo + 1.0) & (kp < lo + period - 1e-9)]
    for k in range(1, passes):
        us.append(r + k * period)
        qs.append(join)
        kps.append(later + k * period)
    us.append(np.array([lo + passes * period]))
    qs.append(interp_rows(np.array([lo + period]), u, q))
    return np.concatenate(us), np.concatenate(qs), np.concatenate(kps)
