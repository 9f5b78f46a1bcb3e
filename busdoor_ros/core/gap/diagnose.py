"""Diagnose the sim-to-real gap of one recording: floor, fits, held-out judgement, verdict.

1. Baseline: the linear base-excited SDOF per leaf, fitted on the training blocks (or, with
   baseline='thesis', the thesis' forced SDOF of ch. 5: F = 25 N at 10.73 rad/s, no portal
   input, only its phase fitted), simulated on the held-out blocks: gap_before.
2. Noise floor (floor.py): a parametric bootstrap of the fitted baseline with the noise levels
   measured in the recording; its threshold is the significance test of every gap below.
3. Each named effect of the registry is fitted and judged on the held-out blocks (models.py);
   then every pair of the effects that lowered the gap at all (the best `top_k`), then greedily
   one more effect at a time, with the same held-out discipline (search.py).
4. Verdict: `adequate` (baseline gap within the floor), `explained` (the chosen effects bring it
   into the floor), `partly_explained` (they lower it significantly, a significant gap
   remains), `unexplained` (significant gap, no named effect lowers it significantly).
5. Terms found by sparse regression over a broad library (discover.py) on top of the chosen
   effects (or the baseline), judged on the held-out blocks as the effects are (within the
   floor: the paired test). A verdict within the floor is checked by them (RECHECKED): the
   held-out residual still holds what the measured motion predicts (the residual analysis'
   model error), so `explained` is `partly_explained` and `adequate` is `unexplained`, the
   term said. A stiffness step fitted to a drift was called `explained` (a sibling, named
   with confidence), a coupling under the floor with no named effect for it `adequate`; the
   time-modulated and other-leaf terms of the library still fit what they left. For a gap that
   is not explained, also the residual's signature (signature.py).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from busdoor_ros.core import thesis
from busdoor_ros.core.effects import NAMED
from busdoor_ros.core.effects.measurement import shift
from busdoor_ros.core.errors import ParameterError, RecordingError
from busdoor_ros.core.gap import metrics
from busdoor_ros.core.gap.candidate import Candidate
from busdoor_ros.core.gap.discover import discover
from busdoor_ros.core.gap.fits import MASS_KG, Fit
from busdoor_ros.core.gap.floor import Z_SIGMA, Floor, estimate_floor
from busdoor_ros.core.gap.models import Baseline, Memo, Problem, baseline_of, set_up, single
from busdoor_ros.core.gap.prepare import PORTAL, GapData
from busdoor_ros.core.gap.search import BELOW_FLOOR_REL, TIE_REL, Search, search
from busdoor_ros.core.gap.signature import signature
from busdoor_ros.core.gap.simulate import simulate_model
from busdoor_ros.core.gap.split import BlockSplit
from busdoor_ros.core.modal import AnalyzerConfig, analyze_whole
from busdoor_ros.core.quality import sensor_problems
from busdoor_ros.core.recording import Recording
from busdoor_ros.core.report import json_ready

THESIS_LEAF = dict(m_kg=thesis.LEAF_MASS_KG, k_n_per_m=thesis.LEAF_STIFFNESS_N_PER_M,
                   c_ns_per_m=thesis.LEAF_DAMPING_NS_PER_M)
BASELINES = ("base", "thesis")
VERDICTS = ("adequate", "explained", "partly_explained", "unexplained")
# a verdict within the floor, and what a term discovery keeps beside it makes of it
RECHECKED = {"adequate": "unexplained", "explained": "partly_explained"}


@dataclass
class Settings:
    n_blocks: int = 8
    guard_s: float = 1.0
    margin_rel: float = 0.05  # of the gap above the floor, for a single effect
    combo_margin_rel: float = 0.2  # of the remaining gap above the floor, for one more effect
    band_hz: float = 1.0
    window_s: float = 2.0
    f_lo_hz: float = 3.0
    candidates: tuple[str, ...] = NAMED
    combos: bool = True  # pairs, then greedily beyond
    max_effects: int = 3
    top_k: int = 5
    n_boot: int = 8
    discovery: bool = True
    search_band_hz: tuple[float, float] = (0.0, 0.0)  # the analyzer's (0, 0: automatic)

    def __post_init__(self) -> None:
        self.validate()  # a Settings that exists is a valid one (the node's checks are these)

    def validate(self) -> None:
        if self.n_blocks < 2 or self.n_blocks % 2:
            raise ParameterError(f"n_blocks must be even and >= 2, got {self.n_blocks}")
        if not 0.0 <= self.margin_rel < 1.0:
            raise ParameterError(f"margin_rel must be in [0, 1), got {self.margin_rel}")
        bad = [c for c in self.candidates if c not in NAMED]
        if bad:
            raise ParameterError(f"unknown candidate effect(s) {bad}; choose from {NAMED}")
        if self.n_boot < 2:
            raise ParameterError(f"n_boot must be >= 2, got {self.n_boot}")


@dataclass(frozen=True)
class Signals:
    """What the plots read (core.gap.report): the prepared data and the held-out residuals of
    the baseline and of the chosen model."""

    data: GapData
    before: metrics.Residual
    after: metrics.Residual


@dataclass
class Diagnosis:
    effect: str
    effects: tuple[str, ...]
    verdict: str
    gap_before: float
    gap_after: float
    floor: Floor
    baseline: str
    gap_base: float  # the base-excited SDOF's held-out gap (= gap_before for baseline 'base')
    ranking: list[Candidate]
    combinations: list[Candidate]
    chosen: Candidate
    where: list[dict]
    splits: dict[str, list[dict]]
    splits_after: dict[str, list[dict]]
    base: Fit
    split: BlockSplit
    axes: dict[str, float]
    settings: Settings
    source: str = ""
    elapsed_s: float = 0.0
    timing_s: dict[str, float] = field(default_factory=dict)
    thesis_phase_rad: float | None = None
    signature: list[dict] = field(default_factory=list)
    discovered: list[dict] = field(default_factory=list)
    signals: Signals | None = field(default=None, repr=False)  # for plots, in this process
    excluded: dict[str, str] = field(default_factory=dict)  # door sensor -> why it was left out
    blocks_note: str = ""  # why fewer blocks than Settings.n_blocks (a short record)
    analyzer_start: dict = field(default_factory=dict)  # door -> analyzer_start()'s report
    gap_diff_base: float = math.nan  # the baseline's difference-mode gap (two leaves)
    blocks: list[dict] = field(default_factory=list)  # each held-out block's gaps, threshold

    def __getstate__(self) -> dict:
        """Across processes (gap_node's worker) the verdict and its figures go, not the plots'
        arrays: the node never draws them."""
        return {**self.__dict__, "signals": None}

    @property
    def gap_floor(self) -> float:
        return self.floor.gap_floor

    @property
    def shrink(self) -> float:
        return self.gap_after / self.gap_before if self.gap_before > 0 else math.nan

    @property
    def unexplained_share(self) -> float:
        """Part of the baseline's gap above the floor left after the chosen effects: of the
        difference mode's when the gap is there alone (the verdict's rule); where the total is
        within its floor but a block is not, of the worst such block's."""
        if self.verdict == "adequate":
            return 0.0
        if self.verdict == "unexplained":  # no named effect took any of it (within the floor too)
            return 1.0
        f = self.floor
        if hidden_in_difference(self.gap_base, self.gap_diff_base, f):
            return _share(self.gap_diff_base, self.chosen.gap_diff, f.diff_floor)
        share = _share(self.gap_base, self.gap_after, f.gap_floor)
        if self.verdict == "partly_explained" and share == 0.0:  # a block above its own floor
            share = max((_share(b["gap_before"], b["gap_after"], b["gap_floor"])
                         for b in self.blocks if b["gap_after"] > b["threshold"]), default=0.0)
        return share

    @property
    def alternatives(self) -> list[Candidate]:
        """Significant models with one effect of the chosen ones swapped whose held-out gap is
        within what noise makes of a gap (the floor's threshold above its mean) of the chosen
        one's: the data do not tell them from it (beside a clip on a quiet excerpt a tone, a
        coupling and a tilt all took the second place to within 1 %)."""
        if self.verdict == "adequate" or not self.chosen.names:
            return []
        band = self.floor.threshold - self.floor.gap_floor
        mine = set(self.chosen.names)
        pool = self.ranking if len(mine) == 1 else self.combinations
        return sorted((c for c in pool if c.significant and len(c.names) == len(mine)
                       and len(mine - set(c.names)) == 1 and c.gap <= self.chosen.gap + band),
                      key=lambda c: c.gap)

    def to_json(self) -> dict:
        params = {"baseline": self.base.baseline_json(), "mass_assumed_kg": MASS_KG,
                  "effects": [t.to_json() for t in self.chosen.terms]}
        if self.chosen.terms:
            params["effect"] = self.chosen.terms[0].to_json()
        if self.baseline == "thesis":
            params["thesis"] = dict(THESIS_LEAF, f_n=thesis.FORCE_N,
                                    omega_rad_s=thesis.FORCE_OMEGA_RAD_S,
                                    phase_rad=self.thesis_phase_rad)
        return {
            "verdict": self.verdict,
            "effect": self.effect,
            "effects": list(self.effects),
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "gap_floor": self.gap_floor,
            "unexplained_share": self.unexplained_share,
            "shrink": self.shrink,
            "alternatives": [{"effects": list(c.names), "gap": c.gap}
                             for c in self.alternatives],
            "difference_mode": {
                "gap_before": self.gap_diff_base, "gap_after": self.chosen.gap_diff,
                "gap_floor": self.floor.diff_floor,
                "significant_before": self.floor.diff_significant(self.gap_diff_base),
                "what": "held-out gap of the leaves' difference (left - right) with its own "
                        "floor: in-phase leaves hide a coupling from the total"},
            "floor": self.floor.to_json(),
            "baseline": self.baseline,
            "gap_base": self.gap_base,
            "ranking": [c.to_json() for c in self.ranking],
            "combinations": [c.to_json() for c in self.combinations],
            "signature": self.signature,
            "discovered": self.discovered,
            "where": self.where,
            "splits": self.splits,
            "params": params,
            "units": {"gap": "held-out residual energy / door y energy (0.5 Hz - Nyquist)",
                      "params": "SI, names carry units; mass assumed"},
            "held_out_s": [list(b) for b in self.split.held_out_s()],
            "blocks": self.blocks,
            "train_s": [[i0 / self.split.fs_hz, i1 / self.split.fs_hz]
                        for i0, i1 in self.split.train],
            "unmodelled_axes": self.axes,
            "decision": decision_rule(self.settings, self.split),
            "n_blocks": self.settings.n_blocks,
            # door -> the analyzer's f0 / zeta / delay on the same data and what the gap took
            "analyzer_start": json_ready(self.analyzer_start),
            "blocks_note": self.blocks_note,
            "source": self.source,
            "excluded_sensors": self.excluded,
            "elapsed_s": self.elapsed_s,
            "timing_s": self.timing_s,
        }



def _share(before: float, after: float, floor: float) -> float:
    excess = before - floor
    return float(np.clip((after - floor) / excess, 0.0, 1.0)) if excess > 0 else 0.0


def exclude_bad_sensors(rec: Recording) -> tuple[Recording, dict[str, str]]:
    """Drop dead, stuck or spiking door sensors (named); refuse when the portal or every door
    is bad: a diagnosis of a dead sensor would be a perfect fit of nothing."""
    if PORTAL not in rec.sensors or rec.n_samples < 2 or rec.n_samples < int(15 * rec.fs_hz):
        return rec, {}  # prepare() refuses these with its own message
    where = rec.source or "recording"
    # the y axes are modelled; a dead x or z only leaves the tilt and a noise estimate out
    # one-sample spikes are glitches the reader bridged and counted (core.sources): what
    # spike_mask still finds here is motion (an impact rings on, a bridged glitch does not)
    problems = {s: why for s, why in sensor_problems(rec, ("y",)).items()
                if not _saturated(rec, s, why) and not why.startswith("spiking")}
    if PORTAL in problems:
        raise RecordingError(f"{where}: sensor portal is {problems[PORTAL]}; the gap needs it")
    doors = [s for s in rec.sensors if s != PORTAL]
    good = [s for s in doors if s not in problems]
    if doors and not good:
        what = "; ".join(f"{s} is {problems[s]}" for s in doors)
        raise RecordingError(f"{where}: no usable door sensor: {what}")
    excluded = {s: problems[s] for s in doors if s in problems}
    if not excluded:
        return rec, {}
    accel = {s: v for s, v in rec.accel.items() if s not in excluded}
    return Recording(rec.time_s, accel, rec.units, rec.source, dict(rec.skipped_rows)), excluded


def _saturated(rec: Recording, sensor: str, why: str) -> bool:
    """A 'stuck' door y that repeats only its two extremes is a saturating sensor (flat tops):
    it still measures between them, and sensor_clipping is the effect that models it."""
    if sensor == PORTAL or not why.startswith("stuck: y"):
        return False
    y = rec.accel_ms2(sensor)[:, 1]
    same = y[1:] == y[:-1]
    at_top = np.isclose(np.abs(y[1:]), np.max(np.abs(y)))
    return bool(np.mean(at_top[same]) > 0.9)


CLOCK_DELAY_MIN_S = 0.002  # a door-minus-portal delay beyond this between separate clocks


def analyzer_start(rec: Recording, settings: Settings):
    """(rec, prior, start) from the analyzer's estimate on the same data (the reference fit
    over --search-band's band); start: door -> the analyzer's f0, zeta, delay with their
    intervals and what the gap took from them (for the JSON).

    - prior, for sensors on separate clocks only: their relative motion, which the gap's
      equation-error fit integrates, is the difference of two nearly equal signals off
      resonance, each on its own interpolated clock (the cubic's error at 22 Hz and 120 Hz
      is 4 % of the amplitude): (Fit, GapData, train mask) -> Fit giving a leaf the
      analyzer's f0 and zeta (quality good or uncertain) where the gap's fit lies more than
      PRIOR_CI_MARGIN half-intervals from the analyzer's and the analyzer's predicts the
      training blocks better (output error, what the gap judges by): a 120 Hz shake table's
      22 Hz frame came out at 10-21 Hz, its held-out gap above 1. With shared stamps the gap
      keeps its own fit, on which its candidates' fits build (a tilted sensor's tilt is read
      against it; on the bundled sample it is 0.05-0.1 % below the analyzer's f0);
    - sensors on separate clocks (one file per sensor, '<sensor>_time' columns, or a stream
      interpolated onto the grid: alignment's own_clock) lag each other by what their clocks
      do, not the door: a significant analyzer delay (interval clear of 0, above
      CLOCK_DELAY_MIN_S) is taken out of the door before the gap (the door advanced by it);
      on one clock a delay stays an effect to diagnose."""
    if PORTAL not in rec.sensors or rec.n_samples < int(15 * rec.fs_hz):
        return rec, None, {}
    duration_s = rec.n_samples / rec.fs_hz
    cfg = AnalyzerConfig(sensors=rec.sensors, reference=PORTAL, min_window_s=min(20.0, duration_s),
                         search_band_hz=settings.search_band_hz)  # fmt: skip
    whole = analyze_whole(rec, cfg)
    estimates = {d: e for d, e in whole.estimates.items() if e.has_estimate
                 and e.quality in ("good", "uncertain")}  # fmt: skip
    start, accel = {}, dict(rec.accel)
    for door, e in estimates.items():
        own_clock = rec.alignment.get(door, {}).get("own_clock", False)
        lo, hi = e.delay_s_ci95 or (0.0, 0.0)
        significant = abs(e.delay_s or 0.0) > CLOCK_DELAY_MIN_S and (lo > 0 or hi < 0)
        start[door] = {
            "f0_hz": e.f0_hz, "f0_hz_ci95": e.f0_hz_ci95, "zeta": e.zeta,
            "zeta_ci95": e.zeta_ci95, "quality": e.quality, "sensor_delay_s": e.delay_s,
            "sensor_delay_s_ci95": e.delay_s_ci95,
            "sensor_delay_taken_out": bool(own_clock and significant),
            "baseline_from_analyzer": False,
        }  # fmt: skip
        if own_clock and significant:
            accel[door] = np.column_stack([shift(accel[door][:, j], -e.delay_s, rec.fs_hz)
                                           for j in range(3)])  # fmt: skip
    if any(d["sensor_delay_taken_out"] for d in start.values()):
        rec = rec._like(rec.time_s, accel)
    if not any(a.get("own_clock") for a in rec.alignment.values()):
        return rec, None, start  # one clock: the gap's own baseline

    def prior(fit, data, train):
        """The analyzer's leaf where the two disagree and it predicts the training blocks
        better (the output error the gap judges by)."""
        b_z, b_zd = dict(fit.b_z), dict(fit.b_zd)
        for door, e in estimates.items():
            if door not in b_z:
                continue
            w_fit = math.sqrt(max(b_z[door], 0.0))
            zeta_fit = b_zd[door] / (2 * w_fit) if w_fit > 0 else 0.0
            if _within(w_fit / (2 * math.pi), e.f0_hz, e.f0_hz_ci95) and _within(
                    zeta_fit, e.zeta, e.zeta_ci95):
                continue
            w0 = 2 * math.pi * e.f0_hz
            b_z[door], b_zd[door] = w0 * w0, 2 * e.zeta * w0
        if (b_z, b_zd) == (fit.b_z, fit.b_zd):
            return fit
        theirs = replace(fit, b_z=b_z, b_zd=b_zd)
        ours_ms2 = simulate_model(fit, data).accel_ms2
        theirs_ms2 = simulate_model(theirs, data).accel_ms2
        for door in data.doors:
            if b_z[door] == fit.b_z[door]:
                continue
            measured = data.accel_ms2[door][train]
            err = [float(np.sum((p[door][train] - measured) ** 2)) for p in (ours_ms2, theirs_ms2)]
            if not err[1] < err[0]:  # NaN (a diverging law) keeps the gap's own
                b_z[door], b_zd[door] = fit.b_z[door], fit.b_zd[door]
            else:
                start[door]["baseline_from_analyzer"] = True
        return replace(fit, b_z=b_z, b_zd=b_zd)

    return rec, prior, start


PRIOR_CI_MARGIN = 3.0  # the gap's own value this many half-intervals from the analyzer's


def _within(value: float, estimate: float, ci95) -> bool:
    """value within PRIOR_CI_MARGIN half-widths of the analyzer's 95 % interval."""
    half = 0.5 * (ci95[1] - ci95[0])
    return abs(value - estimate) <= PRIOR_CI_MARGIN * half


def blocks_for(rec: Recording, settings: Settings) -> tuple[Settings, str]:
    """Settings with as many blocks as the record holds (even, <= n_blocks; each longer than
    two guards and a second after the 1 s start-up skip), and a note when fewer: a 15-25 s
    record is diagnosed on fewer, not refused."""
    if rec.n_samples < 2:
        return settings, ""
    duration_s = rec.n_samples / rec.fs_hz
    fits = int((duration_s - 1.0) / (2 * settings.guard_s + 1.0) * 0.999) // 2 * 2
    if fits >= settings.n_blocks or fits < 2:
        return settings, ""
    return replace(settings, n_blocks=fits), (
        f"{fits} blocks instead of {settings.n_blocks}: the {duration_s:.3g} s record holds "
        f"no more blocks longer than {2 * settings.guard_s + 1:g} s")


def decision_rule(settings: Settings, split: BlockSplit) -> dict:
    return {
        "rule": "cross-validated margin over the noise floor",
        "single": f"lowers the held-out gap by >= {settings.margin_rel:g} of (gap_before - "
                  "floor), raises the residual energy in at most one held-out block (a change "
                  f"below {TIE_REL:g} of a block's noise-floor energy is a tie) and lowers it "
                  "in one at least",
        "within_floor": f"a gap within the floor: an effect lowers it by >= "
                        f"{BELOW_FLOOR_REL:g} of itself, in all held-out blocks but one, "
                        f"saving >= {Z_SIGMA:g} sd of what the shared held-out noise gives "
                        "by chance (paired on the same samples; for a single over both folds "
                        "of a two-fold cross-fit, the blocks' roles swapped)",
        "combination": f"one more effect lowers the held-out gap of the combination without it "
                       f"by >= {settings.combo_margin_rel:g} of its gap above the floor, on "
                       f"the same block rule (a rise below {TIE_REL:g} of the residual the "
                       "combination without it leaves in the block is a tie too)",
        "explained": "the chosen effects' gap is within the floor's threshold, and every "
                     "held-out block's within its own (the blocks one Bonferroni family)",
        "rechecked": "a verdict within the floor meets discovery: a term kept on the same "
                     "rules makes adequate unexplained and explained partly_explained",
        "margin_rel": settings.margin_rel, "combo_margin_rel": settings.combo_margin_rel,
        "max_block_losses": len(split.held_out) - min_wins(split),
    }


def min_wins(split: BlockSplit) -> int:
    return max(1, len(split.held_out) - 1)


def thesis_prediction(data: GapData, split: BlockSplit) -> tuple[dict[str, np.ndarray], float]:
    """Thesis ch. 5 forced SDOF, steady state; its phase (not given) fitted on training blocks."""
    m, k, c = thesis.LEAF_MASS_KG, thesis.LEAF_STIFFNESS_N_PER_M, thesis.LEAF_DAMPING_NS_PER_M
    w = thesis.FORCE_OMEGA_RAD_S
    amp = thesis.FORCE_N / m * w**2 / math.hypot(k / m - w**2, c / m * w)  # |z''|, m/s^2
    train = split.mask("train")
    t = data.t_s[train]
    s, co = np.sin(w * t), np.cos(w * t)
    y = sum(data.accel_ms2[d][train] for d in data.doors)
    phase = math.atan2(float(co @ y), float(s @ y))  # y ~ amp sin(w t + phase)
    pred = amp * np.sin(w * data.t_s + phase)
    return {d: pred for d in data.doors}, phase


def verdict_of(none: Candidate, chosen: Candidate, floor: Floor,
               door_blocks: np.ndarray | None = None) -> str:
    """Adequate: both gaps (the total and, with two leaves, the difference mode's) within their
    floors and no named effect significant (within the floor: search.judge's paired test).
    Explained: the total within its floor, and the difference mode too when the gap was
    in it alone (a gap the total hides), and, given the door's energy in each held-out block
    (door_blocks), every block's gap within its own: a named effect claims the whole record
    (a drift fitted to a withheld step met the total's threshold while the blocks around the
    step stood 4-10 sd above theirs). Not for adequate: a force nobody measures is rarely
    steady (gusts, passengers), and a healthy door is not called for one loud block. Where the
    total gap is significant, the difference mode of the right model is often not in its
    floor: a small signal, it shows a 1 % error of either leaf's fit (a tone's or a delay's):
    a fifth of the right single answers of the benchmark read `partly_explained` for that."""
    if not chosen.names:
        return "adequate" if floor.consistent(none.gap, none.gap_diff) else "unexplained"
    diff = chosen.gap_diff if hidden_in_difference(none.gap, none.gap_diff, floor) else math.nan
    blocks_ok = door_blocks is None or floor.blocks_consistent(
        metrics.block_gaps(chosen.block_energy, door_blocks))
    return "explained" if floor.consistent(chosen.gap, diff) and blocks_ok else "partly_explained"


def usable_floor(p: Problem, b: Baseline, memo: Memo, settings: Settings) -> Floor:
    """The floor of the baseline's replicates or, where that one is not usable (a degenerate
    baseline: a strong tone or a lag pulled its k and c, and the refits of so sharp a
    resonance scatter over the held-out blocks by more than the door's energy), of the linear
    door of the named single that fits the held-out blocks best: its k and c, fitted beside
    the effect, are the nearest door that is not degenerate, and the floor is what noise
    does to a door, whichever (a tone with a clip: 0.88 from the baseline, 0.05 so)."""
    floor = estimate_floor(p, b, memo, settings)
    if floor.usable:
        return floor
    fitted = [c for c in (single(p, b, memo, n) for n in settings.candidates)
              if c.feasible and c.gap < b.none.gap and c.fit is not None]
    if not fitted:
        return floor
    best = min(fitted, key=lambda c: c.gap)
    door = replace(b.fit, b_z=dict(best.fit.b_z), b_zd=dict(best.fit.b_zd), terms=())
    theirs = estimate_floor(p, baseline_of(p, memo, door), memo, settings)
    if not theirs.usable:
        return floor
    theirs.method += (f"; of the linear door fitted beside {best.names[0]} (the baseline's "
                      f"own floor {floor.gap_floor:.3g} is not usable)")
    theirs.beside = best.names[0]
    return theirs


def held_out_blocks(split: BlockSplit, none: Candidate, chosen: Candidate, floor: Floor,
                    door_blocks: np.ndarray) -> list[dict]:
    """Per held-out block: its span, the baseline's and the chosen model's gap, the floor's."""
    n = len(split.held_out)
    floor_gap = floor.block_floor if len(floor.block_floor) == n else [math.nan] * n
    threshold = floor.block_threshold if len(floor.block_threshold) == n else [math.nan] * n
    before, after = (metrics.block_gaps(c.block_energy, door_blocks) for c in (none, chosen))
    return [{"span_s": list(span), "gap_before": float(b), "gap_after": float(a),
             "gap_floor": float(f), "threshold": float(t)}
            for span, b, a, f, t in zip(split.held_out_s(), before, after, floor_gap,
                                        threshold, strict=True)]


def hidden_in_difference(gap: float, gap_diff: float, floor: Floor) -> bool:
    """The baseline's gap is significant in the difference mode only."""
    return floor.consistent(gap) and floor.diff_significant(gap_diff)


def diagnose(rec: Recording, baseline: str = "base", settings: Settings | None = None,
             fitted: tuple[Problem, Baseline, Memo] | None = None,
             floor: Floor | None = None) -> Diagnosis:
    """The pipeline: sensors checked, blocks for the record's length, the analyzer's start
    (models.set_up: prepared once, the baseline fitted), the floor, the search, the verdict,
    and for a gap not explained its signature and discovered terms.

    fitted / floor: those of an earlier diagnosis of the same recording, its memo with them
    (the benchmark diagnoses it again with an effect withheld: fits are memoised per effect)."""
    started = time.perf_counter()
    settings = settings or Settings()
    settings.validate()
    if baseline not in BASELINES:
        raise ParameterError(f"baseline must be one of {BASELINES}, got {baseline!r}")
    excluded: dict[str, str] = {}
    blocks_note = ""
    start: dict = {}
    if fitted is None:  # a recording set up before has its sensors checked already
        rec, excluded = exclude_bad_sensors(rec)
        settings, blocks_note = blocks_for(rec, settings)
        prior = None
        if baseline == "base":
            rec, prior, start = analyzer_start(rec, settings)
        fitted = set_up(rec, settings, prior)
    p, b, memo = fitted
    timing = {}
    floor = floor or usable_floor(p, b, memo, settings)
    timing["floor_s"] = time.perf_counter() - started
    found: Search = search(p, b, memo, floor, settings, min_wins(p.split))
    timing.update(found.timing_s)
    none, chosen = b.none, found.chosen
    door_blocks = none.residual.ref_block_energies(p.split)
    verdict = verdict_of(none, chosen, floor, door_blocks)
    if verdict == "adequate":
        chosen = none
    discovered: list[dict] = []
    if settings.discovery:
        t0 = time.perf_counter()
        discovered = discover(p, b, memo, chosen, floor, settings)
        timing["discovery_s"] = time.perf_counter() - t0
        if discovered and verdict in RECHECKED:  # held-out evidence of more (module doc)
            verdict = RECHECKED[verdict]
    effect = found.best_single.name if verdict != "adequate" and found.best_single else "none"
    data, split = p.data, p.split
    after_res = chosen.residual or none.residual
    thesis_phase = None
    if baseline == "thesis":
        pred, thesis_phase = thesis_prediction(data, split)
        before_res = metrics.residual(data, pred, split)
    else:
        before_res = none.residual
    parts = metrics.splits(data, before_res, split, settings.band_hz, settings.window_s)
    parts_after = metrics.splits(data, after_res, split, settings.band_hz, settings.window_s)
    diag = Diagnosis(
        effect=effect, effects=tuple(chosen.names), verdict=verdict,
        gap_before=before_res.gap(), gap_after=chosen.gap, floor=floor, baseline=baseline,
        gap_base=none.gap, ranking=found.singles, combinations=found.combos, chosen=chosen,
        where=metrics.where(parts, floor_gaps=floor.part_gaps), splits=parts,
        splits_after=parts_after, base=b.fit,
        split=split, axes=metrics.unmodelled_axes(data, split), settings=settings,
        source=rec.source, thesis_phase_rad=thesis_phase,
        signals=Signals(data, before_res, after_res),
        excluded=excluded, gap_diff_base=none.gap_diff, blocks_note=blocks_note,
        analyzer_start=start, blocks=held_out_blocks(split, none, chosen, floor, door_blocks),
    )
    diag.discovered = discovered
    if verdict in ("unexplained", "partly_explained"):
        t0 = time.perf_counter()
        diag.signature = signature(p, b, memo, chosen, floor)
        timing["signature_s"] = time.perf_counter() - t0
    diag.timing_s = timing
    diag.elapsed_s = time.perf_counter() - started
    return diag


__all__ = ["VERDICTS", "Diagnosis", "Settings", "diagnose", "simulate_model",
           "MASS_KG"]
