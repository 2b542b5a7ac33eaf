"""The paper's claims, each checked against a sweep's results (docs/results.md).

A claim compares a controller with its rivals on one metric (VTL+EV's non-EVs wait less
than ETLSA's), or holds a controller's figure under a bound (its waits almost zero at low
and medium volume). It is judged at each volume level of the ramp and over the whole
run, from the paired differences over seeds: a seed is the same demand for every
controller, so the difference between two controllers on one seed is what the
controllers did, and its mean over seeds with Student's 95 % interval says whether the
difference is there. At one level against one rival the claim

- holds where the whole interval lies on the claimed side,
- fails where it lies on the other side,
- is not shown where the interval spans zero (or where fewer than two seeds have both).

A claim holds if it holds everywhere it is made, holds in part where it holds somewhere,
does not hold where it holds nowhere and fails somewhere, and is not shown where the
intervals span zero everywhere; its row says where and by how much.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sim.studies.common import t95

VOLUME = "pcu_per_lane_h"
WHOLE = "whole run"
# "Almost zero": under a second of waiting on average, a tenth of what one red phase of
# the fixed-time light costs a car that meets it (30 s of red: about 15 s on average).
ALMOST_ZERO_S = 1.0

CONTROLLER_NAMES = {"vtl-ev": "VTL+EV", "etlsa": "ETLSA", "vtl-pic": "VTL-PIC",
                    "fixed": "fixed-time", "actuated": "actuated"}


@dataclass(frozen=True)
class Claim:
    text: str  # as the paper makes it
    metric: str  # a column of the results (docs/metrics.md)
    subject: str  # the controller the claim is about
    rivals: tuple[str, ...] = ()  # compared against these; none: against `bound`
    lower_is_better: bool = True
    bound: float | None = None  # an absolute claim: the subject's mean under this
    below_peak: bool = False  # made at the volumes below the ramp's peak only
    unit: str = "s"


PAPER_CLAIMS = (
    Claim("VTL+EV's non-EVs wait less than ETLSA's", "mean_wait_s_nonev", "vtl-ev",
          ("etlsa",)),
    Claim("ETLSA's non-EVs wait less than VTL-PIC's", "mean_wait_s_nonev", "etlsa",
          ("vtl-pic",)),
    Claim("VTL+EV's EVs wait the least", "mean_wait_s_ev", "vtl-ev",
          ("etlsa", "vtl-pic", "fixed", "actuated")),
    Claim("VTL+EV's non-EV waits are almost zero at low and medium volume",
          "mean_wait_s_nonev", "vtl-ev", bound=ALMOST_ZERO_S, below_peak=True),
    Claim("VTL+EV's EV waits are almost zero at low and medium volume", "mean_wait_s_ev",
          "vtl-ev", bound=ALMOST_ZERO_S, below_peak=True),
    Claim("VTL+EV has the shortest queues", "mean_queue_veh", "vtl-ev",
          ("etlsa", "vtl-pic", "fixed", "actuated"), unit="veh"),
    Claim("VTL+EV has the highest throughput", "throughput_pcu_ln_h", "vtl-ev",
          ("etlsa", "vtl-pic", "fixed", "actuated"), lower_is_better=False,
          unit="pcu/lane/h"),
)


@dataclass(frozen=True)
class Interval:
    mean: float
    half: float  # the 95 % half-width; nan with one seed
    n: int

    def text(self, unit: str) -> str:
        if math.isnan(self.mean):
            return "-"
        spread = "" if math.isnan(self.half) else f" ± {self.half:.1f}"
        return f"{self.mean:.1f}{spread} {unit}"


def interval(values: Sequence[float]) -> Interval:
    data = np.asarray([v for v in values if v is not None and not math.isnan(v)], float)
    n = len(data)
    if n == 0:
        return Interval(math.nan, math.nan, 0)
    half = t95(n) * data.std(ddof=1) / math.sqrt(n) if n >= 2 else math.nan
    return Interval(float(data.mean()), float(half), n)


HOLDS, FAILS, UNCLEAR = "holds", "fails", "not shown"


@dataclass(frozen=True)
class Check:
    """The claim at one level, against one rival (or its bound)."""

    level: str  # a volume ("400") or WHOLE
    rival: str | None  # None: against the bound
    subject: Interval
    other: Interval  # the rival's figure, or the bound (n = 0)
    difference: Interval  # subject minus rival over the seeds both have; vs the bound: subject
    outcome: str


@dataclass(frozen=True)
class Verdict:
    claim: Claim
    checks: tuple[Check, ...]

    @property
    def verdict(self) -> str:
        outcomes = {c.outcome for c in self.checks}
        if not self.checks:
            return "not measured"
        if outcomes == {HOLDS}:
            return "holds"
        if HOLDS in outcomes:
            return "holds in part"
        return "does not hold" if FAILS in outcomes else UNCLEAR

    def why(self) -> str:
        """Where it holds and where not, by how much."""
        if not self.checks:
            return f"no runs of {self.claim.subject} or its rivals with {self.claim.metric}"
        unit = self.claim.unit
        parts = []
        for outcome in (HOLDS, FAILS, UNCLEAR):
            checks = [c for c in self.checks if c.outcome == outcome]
            if not checks:
                continue
            places = "; ".join(_place(c, unit) for c in checks)
            parts.append(f"{outcome}: {places}")
        return ". ".join(parts)


def _place(check: Check, unit: str) -> str:
    where = check.level if check.level == WHOLE else f"{check.level} pcu/lane/h"
    if check.rival is None:
        return f"{where} ({check.subject.text(unit)})"
    name = CONTROLLER_NAMES.get(check.rival, check.rival)
    return f"{where} vs {name} (by {check.difference.text(unit)})"


def _per_seed(results: pd.DataFrame, runs: pd.DataFrame | None,
              metric: str) -> dict[str, pd.DataFrame]:
    """Per level, a table controller x seed of the metric: each run's segments of equal
    volume averaged, and the whole run's figure (from the runs table, where there is one)."""
    out: dict[str, pd.DataFrame] = {}
    per_run = (results.groupby(["controller", "seed", VOLUME])[metric].mean().reset_index())
    for volume, group in per_run.groupby(VOLUME):
        out[f"{volume:g}"] = group.pivot(index="seed", columns="controller", values=metric)
    if runs is not None and metric in runs.columns:
        out[WHOLE] = runs.groupby(["seed", "controller"])[metric].mean().unstack()
    return out


def judge(claim: Claim, results: pd.DataFrame, runs: pd.DataFrame | None = None) -> Verdict:
    """The claim checked at each level of the ramp (below its peak only, for a claim made
    there) and over the whole run."""
    if claim.metric not in results.columns:
        return Verdict(claim, ())
    tables = _per_seed(results, runs, claim.metric)
    volumes = sorted(float(v) for v in results[VOLUME].unique())
    peak = max(volumes) if volumes else math.nan
    checks = []
    for level, table in tables.items():
        if claim.below_peak and (level == WHOLE or float(level) >= peak):
            continue
        if claim.subject not in table.columns:
            continue
        subject = table[claim.subject]
        if claim.bound is not None:
            ours = interval(subject.tolist())
            outcome = (UNCLEAR if ours.n < 2 else HOLDS if ours.mean + ours.half < claim.bound
                       else FAILS if ours.mean - ours.half >= claim.bound else UNCLEAR)
            checks.append(Check(level, None, ours, Interval(claim.bound, math.nan, 0), ours,
                                outcome))
            continue
        for rival in claim.rivals:
            if rival not in table.columns:
                continue
            both = table[[claim.subject, rival]].dropna()
            diff = interval((both[claim.subject] - both[rival]).tolist())
            sign = -1.0 if claim.lower_is_better else 1.0  # > 0: the claimed side
            if diff.n < 2 or math.isnan(diff.half):
                outcome = UNCLEAR
            elif sign * diff.mean - diff.half > 0:
                outcome = HOLDS
            elif sign * diff.mean + diff.half < 0:
                outcome = FAILS
            else:
                outcome = UNCLEAR
            checks.append(Check(level, rival, interval(subject.tolist()),
                                interval(table[rival].tolist()), diff, outcome))
    return Verdict(claim, tuple(checks))


def claims_table(results: pd.DataFrame, runs: pd.DataFrame | None = None,
                 claims: Sequence[Claim] = PAPER_CLAIMS) -> str:
    """The markdown table: a row per claim, the subject's whole-run figure (or at the
    levels where the claim is made), the verdict and where it holds or not."""
    lines = ["| the paper's claim | our figure (mean ± 95 % CI over seeds) | verdict | "
             "where, by how much (differences paired by seed) |", "|---|---|---|---|"]
    for claim in claims:
        verdict = judge(claim, results, runs)
        lines.append(f"| {claim.text} | {_figure(verdict)} | {verdict.verdict} | "
                     f"{verdict.why()} |")
    return "\n".join(lines)


def _figure(verdict: Verdict) -> str:
    claim = verdict.claim
    name = CONTROLLER_NAMES.get(claim.subject, claim.subject)
    if not verdict.checks:
        return "-"
    if claim.bound is not None:
        levels = ", ".join(f"{c.level}: {c.subject.text(claim.unit)}" for c in verdict.checks)
        return f"{name}: {levels} (bound {claim.bound:g} {claim.unit})"
    whole = [c for c in verdict.checks if c.level == WHOLE]
    check = (whole or verdict.checks)[0]  # the whole run's, else the first level's
    where = "" if check.level == WHOLE else f" at {check.level} pcu/lane/h"
    rivals = [c for c in verdict.checks if c.level == check.level]
    others = ", ".join(f"{CONTROLLER_NAMES.get(c.rival or '', c.rival)} "
                       f"{c.other.text(claim.unit)}" for c in rivals)
    return f"{name}{where}: {check.subject.text(claim.unit)}; {others}"
