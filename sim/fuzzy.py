"""The fuzzy switching gain k5 of section 5.1.4: Mamdani inference and its lookup table.

Input: the heading-velocity error e_v (m/s) on [-2.5, 2.5] with seven sets NB .. PB; output:
k5 on [0, 20] with four sets ZO, PS, PM, PB; rules by magnitude (NB, PB -> PB; NM, PM -> PM;
NS, PS -> PS; ZO -> ZO); min implication, max aggregation, centroid defuzzification.

The thesis's description of the sets is garbled (it lists the breakpoints [-2.5, -2, ..., 2.5]
and [0, 2, 5, 9, 13] and calls both "normalized"). The sets chosen here, consistent with it:
- input triangles peak at -2, -1, -0.5, 0, 0.5, 1, 2 (printed breakpoints), feet at the
  neighbouring peaks; NB and PB are shoulders out to the range ends -2.5 and 2.5, and inputs
  beyond the range are clamped to it;
- output sets on the normalized domain [0, 13] with peaks at 0, 5, 9, 13, feet at the
  neighbouring peaks except ZO, whose feet are -2 and the printed 2; PB is a right shoulder;
  the domain is scaled by 20 / 13 onto the printed range [0, 20].
ZO is symmetric about zero (its left half lies below the printed range, so the output
universe starts at -3.08) so that its centroid, k5 at zero error, is exactly 0, as section
5.1.4 asks ("k5 must be set as a very small value or zero"); every other output is inside
[0, 20]. With a ZO confined to [0, 20] k5 bottoms out at 1.03, which in discrete time keeps
sign(s) flipping every step (measured: 100 sign changes/s on a circle, docs/MODEL.md).
k5 rises monotonically with |e_v| to 17.9 for |e_v| >= 2 m/s.

`FuzzyTable` samples the inference on a grid whose nodes include every breakpoint, so linear
interpolation equals the direct inference to `TABLE_TOLERANCE` (tests/sim/test_control.py)
at ~0.6 us per call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from amr_tool.errors import UsageError

Trapezoid = tuple[float, float, float, float]  # (left foot, left top, right top, right foot)

_SCALE = 20.0 / 13.0

#: Largest |table - direct inference| over the input range, asserted by the tests.
TABLE_TOLERANCE = 1e-3


def _scaled(a: float, b: float, c: float, d: float) -> Trapezoid:
    return (a * _SCALE, b * _SCALE, c * _SCALE, d * _SCALE)


@dataclass(frozen=True, slots=True, kw_only=True)
class FuzzySets:
    """Membership functions (trapezoids; triangles have equal tops) and the rule table.

    rules[i] is the output set fired by input set i.
    """

    input_range: tuple[float, float] = (-2.5, 2.5)
    output_range: tuple[float, float] = (-2.0 * _SCALE, 20.0)
    input_names: tuple[str, ...] = ("NB", "NM", "NS", "ZO", "PS", "PM", "PB")
    input_sets: tuple[Trapezoid, ...] = (
        (-2.5, -2.5, -2.0, -1.0),
        (-2.0, -1.0, -1.0, -0.5),
        (-1.0, -0.5, -0.5, 0.0),
        (-0.5, 0.0, 0.0, 0.5),
        (0.0, 0.5, 0.5, 1.0),
        (0.5, 1.0, 1.0, 2.0),
        (1.0, 2.0, 2.5, 2.5),
    )
    output_names: tuple[str, ...] = ("ZO", "PS", "PM", "PB")
    output_sets: tuple[Trapezoid, ...] = (
        _scaled(-2.0, 0.0, 0.0, 2.0),
        _scaled(0.0, 5.0, 5.0, 9.0),
        _scaled(5.0, 9.0, 9.0, 13.0),
        _scaled(9.0, 13.0, 13.0, 13.0),
    )
    rules: tuple[int, ...] = (3, 2, 1, 0, 1, 2, 3)

    def __post_init__(self) -> None:
        if len(self.input_sets) != len(self.input_names) or len(self.rules) != len(self.input_sets):
            raise UsageError("fuzzy sets: input_sets, input_names and rules must match in length")
        if len(self.output_sets) != len(self.output_names):
            raise UsageError("fuzzy sets: output_sets and output_names must match in length")
        if any(not 0 <= r < len(self.output_sets) for r in self.rules):
            raise UsageError(f"fuzzy sets: rules {self.rules} name an output set that is missing")
        for name, traps in (("input_sets", self.input_sets), ("output_sets", self.output_sets)):
            for t in traps:
                if len(t) != 4 or not t[0] <= t[1] <= t[2] <= t[3]:
                    raise UsageError(f"fuzzy sets: {name} entry {t} is not a trapezoid a<=b<=c<=d")
        if not self.input_range[0] < self.input_range[1]:
            raise UsageError(f"fuzzy sets: input_range {self.input_range} is empty")
        if not self.output_range[0] < self.output_range[1]:
            raise UsageError(f"fuzzy sets: output_range {self.output_range} is empty")

    def to_dict(self) -> dict[str, Any]:
        return {
            "input_range": list(self.input_range),
            "output_range": list(self.output_range),
            "input_names": list(self.input_names),
            "input_sets": [list(t) for t in self.input_sets],
            "output_names": list(self.output_names),
            "output_sets": [list(t) for t in self.output_sets],
            "rules": list(self.rules),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FuzzySets:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise UsageError(f"fuzzy sets: unknown key '{unknown[0]}' (known: {sorted(known)})")
        kw: dict[str, Any] = {}
        for key, value in d.items():
            if key.endswith("_sets"):
                kw[key] = tuple(tuple(float(x) for x in t) for t in value)
            elif key.endswith("_range"):
                kw[key] = (float(value[0]), float(value[1]))
            elif key == "rules":
                kw[key] = tuple(int(r) for r in value)
            else:
                kw[key] = tuple(str(n) for n in value)
        return cls(**kw)


def membership(x: np.ndarray, trap: Trapezoid) -> np.ndarray:
    """Degree of membership of x in a trapezoid, shape of x; vertical edges where a == b."""
    a, b, c, d = trap
    x = np.asarray(x, dtype=float)
    rise = (x - a) / (b - a) if b > a else np.where(x >= a, 1.0, 0.0)
    fall = (d - x) / (d - c) if d > c else np.where(x <= d, 1.0, 0.0)
    return np.clip(np.minimum(rise, fall), 0.0, 1.0)


def mamdani(e: np.ndarray, sets: FuzzySets, n_output: int = 20001) -> np.ndarray:
    """Direct Mamdani inference, k5 for each input in e, shape of e.

    Inputs are clamped to the input range; the centroid is taken over `n_output` evenly
    spaced points of the output range (trapezoid rule).
    """
    e = np.clip(np.asarray(e, dtype=float), *sets.input_range)
    flat = e.reshape(-1)
    k = np.linspace(*sets.output_range, n_output)
    shapes = [membership(k, t) for t in sets.output_sets]
    out = np.empty(flat.size)
    for start in range(0, flat.size, 128):  # chunks keep the (N, K) block small
        chunk = flat[start : start + 128]
        fire = [membership(chunk, t) for t in sets.input_sets]
        agg = np.zeros((chunk.size, k.size))
        for j, shape in enumerate(shapes):
            act = np.zeros(chunk.size)
            for i, rule in enumerate(sets.rules):
                if rule == j:
                    act = np.maximum(act, fire[i])
            agg = np.maximum(agg, np.minimum(act[:, None], shape[None, :]))
        area = np.trapezoid(agg, k, axis=1)
        out[start : start + chunk.size] = np.trapezoid(agg * k, k, axis=1) / area
    return out.reshape(e.shape)


@dataclass(frozen=True, slots=True)
class FuzzyTable:
    """k5(e_v) by linear interpolation in a precomputed table (pure Python floats)."""

    lo: float
    hi: float
    inv_step: float
    values: tuple[float, ...] = field(repr=False)

    def __call__(self, e_v: float) -> float:
        if e_v <= self.lo:
            return self.values[0]
        if e_v >= self.hi:
            return self.values[-1]
        pos = (e_v - self.lo) * self.inv_step
        i = int(pos)
        if i >= len(self.values) - 1:
            return self.values[-1]
        frac = pos - i
        v0 = self.values[i]
        return v0 + frac * (self.values[i + 1] - v0)


@lru_cache(maxsize=8)
def build_table(sets: FuzzySets, step: float = 0.00125) -> FuzzyTable:
    """Sample `mamdani` (4001 output points) every `step` over the input range.

    0.00125 puts a node on each breakpoint of the default sets (multiples of 0.5). Measured
    against a 400001-point inference: 2e-6 at the nodes, 6e-4 at worst between them (next to
    e_v = 0, where k5 rises steeply); builds in about 0.25 s, once per set definition.
    """
    lo, hi = sets.input_range
    n = round((hi - lo) / step)
    grid = lo + np.arange(n + 1) * ((hi - lo) / n)
    values = mamdani(grid, sets, n_output=4001)
    return FuzzyTable(lo=lo, hi=hi, inv_step=n / (hi - lo), values=tuple(values.tolist()))
