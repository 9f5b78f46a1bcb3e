"""Which named effects, alone or together, lower the held-out gap significantly.

Singles: every candidate effect is fitted and simulated; it is significant when it lowers the
held-out gap by at least margin_rel of the gap above the floor (gap_before - floor) AND raises
the residual energy in at most one held-out block (a change below TIE_REL of a block's
noise-floor energy is a tie) while lowering it in one at least. Or, with two leaves and the
reference's or the candidate's total gap within its floor, the same of the difference mode's
gap (a significant one, against its own floor and blocks), the total residual energy raised in
no more blocks: a coupling of in-phase leaves shows there only. Not while both totals are
significant: the two leaves' misfits then differ a little and fill the small difference mode,
and a coupling takes them up (a door-sensor delay withheld: coupling cut the difference mode's
gap by 80-96 % and was named, the total gap falling 1-4 %).

Within the floor (the reference's gap within its threshold: no margin over it to measure) an
effect is significant when it removes BELOW_FLOOR_REL of the reference's held-out residual,
wins all held-out blocks but one and saves Z_SIGMA sd of what chance gives on the same samples
(paired_z): the floor's noise is common to both models, so a paired comparison sees an effect
under the floor's level (a weak coupling or cubic spring beside an unmeasured force: the doors
were called adequate). With both of the reference's gaps within their floors the difference
mode is judged the same way, paired (a coupling beside a clip). A single's paired z is over
both folds of a two-fold cross-fit (models.other_fold: the blocks' roles swapped, the whole
record held out once), a combination's over the first: the other fold is fitted only for the
singles that pass every other test (both folds for combinations moved two bus-floor pairs
each way, added a coupling beside stops and cost 15 % more time).

Combinations: all pairs of the `top_k` singles that lowered the gap at all (feasible, gap below
the baseline's) and of those that won most held-out blocks though their total rose, every
significant single and every pool member that pins readings (a clip) with each other effect,
and the COMPLEMENTARY_PAIRS
pairs whose members fit different held-out blocks (complementary), then greedily one more
effect to the best combination until max_effects; among the rivals of the final one within the
noise of its gap, the one that fits more held-out blocks better is chosen (by_blocks). A
combination is significant when it is significant against the baseline AND lowers the gap of
its best sub-combination (the better member, for a pair) by at least combo_margin_rel of that
one's gap above the floor, raising no more than one block's energy (a rise below TIE_REL of the
residual the sub-combination leaves in the block is a tie): every member is needed. A tie is
never less than the median block's (_at_least_typical: a block spent at a sensor's rail holds
no energy).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field, replace

import numpy as np

from busdoor_ros.core.effects import spec
from busdoor_ros.core.gap.candidate import Candidate
from busdoor_ros.core.gap.floor import NOISE_SEGMENT_S, Z_SIGMA, Floor
from busdoor_ros.core.gap.models import Baseline, Memo, Problem, combo, other_fold, single

TIE_REL = 0.1
# Within the floor an effect must remove this share of the held-out residual it is judged
# against (the floor's noise included): on 70 linear doors under unmeasured forcing the best
# of the ten effects removed at most 4.2 % (a spurious tone fits the bus floor's lines by 1 %
# at 5 sd), so smaller savings, however consistent, are no evidence of a named effect.
BELOW_FLOOR_REL = 0.1
COMPLEMENTARY_PAIRS = 2  # pairs tried for fitting different held-out blocks (complementary)


@dataclass
class Search:
    singles: list[Candidate]  # incl. the baseline ('none'), sorted by held-out gap
    combos: list[Candidate]
    chosen: Candidate
    best_single: Candidate | None
    timing_s: dict[str, float] = field(default_factory=dict)


@dataclass
class BlockNoise:
    """Each held-out block's noise-floor energy: gap_floor times its door energy, and the same
    for the difference mode (None with one leaf)."""

    total: np.ndarray
    diff: np.ndarray | None = None
    held_out: tuple[tuple[int, int], ...] = ()  # the held-out blocks' sample ranges
    lag: int = 0  # the noise's correlation span, samples (the floor's 1 s grid)


def judge(c: Candidate, ref: Candidate, floor: Floor, margin: float, wins_needed: int,
          noise: BlockNoise, nested: bool = False, fold=None) -> Candidate:
    """c judged against ref: a copy with its improvement, blocks won / lost and significance
    (the memo's candidate stays as fitted).

    TIE_REL of a block's noise-floor energy is a tie: an effect that acts in bursts, a clip
    or a stop, changes nothing in the blocks without. Nested (one more effect against the
    combination without it): TIE_REL of the residual that one leaves in the block, if more;
    the shared members are refitted with the new one, and where the new one does not act that
    moves the residual by a share of what is left there, not of the noise.

    fold: () -> (c, ref, noise) of the same models on the other fold (the blocks' roles
    swapped), asked for only where the paired z decides: the z is then over both folds."""
    def z(difference: bool = False) -> float:
        if fold is None:
            return paired_z(c, ref, noise, difference)
        other = fold()  # a model that cannot be fitted on the other half has no evidence there
        if not other[0].feasible or other[0].residual is None:
            return 0.0
        return paired_z(c, ref, noise, difference, (other,))

    tie = _at_least_typical(np.maximum(noise.total, ref.block_energy) if nested else noise.total)
    improvement, block_wins, block_losses = _blocks(
        c.gap, ref.gap, floor.gap_floor, c.block_energy, ref.block_energy, tie)
    allowed = c.block_energy.size - wins_needed
    total = (ref.gap > floor.threshold and improvement >= margin and block_wins >= 1
             and block_losses <= allowed)
    if not total and ref.gap <= floor.threshold:  # no margin over the floor to measure
        total = (c.gap <= (1 - BELOW_FLOOR_REL) * ref.gap and block_wins >= wins_needed
                 and block_losses <= allowed and z() >= Z_SIGMA)
    diff, improvement_diff = False, c.improvement_diff_rel
    # the difference mode only with a total in its floor (see the module doc)
    if (noise.diff is not None and floor.consistent(min(ref.gap, c.gap))
            and floor.diff_significant(ref.gap_diff)):
        tie_diff = _at_least_typical(np.maximum(noise.diff, ref.diff_block_energy) if nested
                                     else noise.diff)
        improvement_diff, wins, losses = _blocks(
            c.gap_diff, ref.gap_diff, floor.diff_floor, c.diff_block_energy,
            ref.diff_block_energy, tie_diff)
        diff = (improvement_diff >= margin and wins >= 1 and losses <= allowed
                and block_losses <= allowed)
    elif (noise.diff is not None and c.diff_block_energy is not None
          and floor.consistent(ref.gap, ref.gap_diff)):  # both of ref's gaps within the floor
        wins = int(np.sum(c.diff_block_energy < ref.diff_block_energy))
        diff = (c.gap_diff <= (1 - BELOW_FLOOR_REL) * ref.gap_diff and wins >= wins_needed
                and block_losses <= allowed
                and z(difference=True) >= Z_SIGMA)
    return replace(c, improvement_rel=improvement, block_wins=block_wins,
                   block_losses=block_losses, improvement_diff_rel=improvement_diff,
                   significant=bool(c.feasible and (total or diff) and floor.usable))


def _at_least_typical(tie: np.ndarray) -> np.ndarray:
    """Each block's tie energy, at least the median block's: a block the door sensor spent
    pinned at a rail holds no energy and no noise (0.06 against 28 in the others counted as a
    loss, and a clip's partner lost two blocks it changed by nothing)."""
    return np.maximum(tie, float(np.median(tie)))


def _blocks(gap, ref_gap, floor_gap, energy, ref_energy, tie):
    """Improvement over the gap above the floor, blocks won and lost (a rise above TIE_REL
    times `tie`)."""
    excess = max(ref_gap - floor_gap, 1e-3 * floor_gap, 1e-12)
    change = energy - ref_energy
    return ((ref_gap - gap) / excess, int(np.sum(change < 0)),
            int(np.sum(change > TIE_REL * tie)))


def block_noise(p: Problem, b: Baseline, floor: Floor) -> BlockNoise:
    res, split = b.none.residual, p.split
    diff = res.diff_block_energies(split, ref=True)
    return BlockNoise(floor.gap_floor * res.ref_block_energies(split),
                      None if diff is None or not np.isfinite(floor.diff_floor)
                      else floor.diff_floor * diff, split.held_out,
                      int(round(NOISE_SEGMENT_S * split.fs_hz)))


def paired_z(c: Candidate, ref: Candidate, noise: BlockNoise, difference: bool = False,
             folds: tuple = ()) -> float:
    """How many sd of chance the held-out residual energy c saves over ref is, on the same
    held-out samples, whose noise (sensors, unmeasured force) both leave. With d = r_ref - r_c
    the saving is E_ref - E_c = <r_ref + r_c, d>; were ref's residual noise n alone (d fitted
    on training data, independent of the held-out noise) it would be 2 <n, d> - |d|^2, of
    variance 4 sum_tau R_n(tau) R_d(tau): R_n the autocovariance of the noise (taken from c's
    residual, both leaves and their cross terms, Bartlett-tapered over `lag`), R_d the
    autocorrelation of d, per held-out block (independent) and summed. difference: of the
    leaves' difference mode (left - right). folds: (c, ref, noise) of other folds, whose
    held-out blocks are the others: their savings and variances add."""
    parts = [_paired(*f, difference) for f in ((c, ref, noise), *folds)]
    saving, var = sum(p[0] for p in parts), sum(p[1] for p in parts)
    return saving / (2.0 * np.sqrt(var)) if var > 0 else 0.0


def _paired(c: Candidate, ref: Candidate, noise: BlockNoise, difference: bool
            ) -> tuple[float, float]:
    """paired_z's saving and variance on one fold's held-out blocks."""
    if c.residual is None or ref.residual is None or not noise.held_out:
        return 0.0, 0.0

    def rows(r: dict, i0: int, i1: int) -> np.ndarray:
        x = np.array([v[i0:i1] for v in r.values()])
        return x[:1] - x[1:2] if difference else x

    saving, var = 0.0, 0.0
    for i0, i1 in noise.held_out:
        rc, rr = rows(c.residual.r, i0, i1), rows(ref.residual.r, i0, i1)
        d = rr - rc
        saving += float(np.sum((rr + rc) * d))
        n = rc.shape[1]
        lag = min(noise.lag, n - 1)
        m = 1 << int(np.ceil(np.log2(2 * n)))
        fr, fd = np.fft.rfft(rc, m, axis=1), np.fft.rfft(d, m, axis=1)
        taper = np.zeros(m)
        taper[: lag + 1] = 1.0 - np.arange(lag + 1) / (lag + 1)
        taper[m - lag:] = taper[1: lag + 1][::-1]
        for a in range(rc.shape[0]):
            for b in range(rc.shape[0]):
                r_n = np.fft.irfft(fr[a] * np.conj(fr[b]), m) / n
                r_d = np.fft.irfft(fd[a] * np.conj(fd[b]), m)
                var += float(np.sum(taper * r_n * r_d))
    return saving, var


def search(p: Problem, b: Baseline, memo: Memo, floor: Floor, settings,
           wins_needed: int) -> Search:
    t0 = time.perf_counter()
    none = b.none
    noise = block_noise(p, b, floor)
    singles = []
    for name in settings.candidates:
        def fold(n=name):
            return other_fold_model(p, memo, floor, n)

        singles.append(judge(single(p, b, memo, name), none, floor, settings.margin_rel,
                             wins_needed, noise, fold=fold))
    t_single = time.perf_counter() - t0
    sig = [c for c in singles if c.significant]
    best_single = min(sig, key=lambda c: c.gap) if sig else None
    chosen = best_single or none
    combos: list[Candidate] = []
    if settings.combos and settings.max_effects >= 2:
        pool = sorted((c for c in singles if c.feasible and c.gap < none.gap),
                      key=lambda c: c.gap)[: settings.top_k]
        # and those that fit most held-out blocks better though their total rose: one loud
        # block, where a partner acts, misfit (a tone beside stops: 3 blocks of 4 won, the
        # total 1.92 -> 1.93; with the stops 0.07)
        pool += [c for c in singles if c.feasible and c not in pool and c.gap >= none.gap
                 and c.block_wins > c.block_energy.size / 2]
        rank = {c.names[0]: i for i, c in enumerate(sorted(singles, key=lambda c: c.gap))}
        pairs = {tuple(sorted((a.names[0], b.names[0]), key=rank.get))
                 for a, b in itertools.combinations(pool, 2)}
        # each significant effect with every other one: finds the masked ones (a tone beside
        # impacts fits worse than none alone, and the best single need not be the true one)
        # and each effect that pins readings (a clip) with every other one: it pins the peaks
        # where a stop or a hardening acts, which then fits infeasibly alone (a clip beside a
        # cubic spring, not significant alone: 0.43 -> 0.18 with it, floor 0.20)
        pairs |= {tuple(sorted((a.names[0], c.names[0]), key=rank.get))
                  for a in (*sig, *(c for c in pool if spec(c.names[0]).pinned))
                  for c in singles if c is not a}
        pairs |= {tuple(sorted((a.names[0], c.names[0]), key=rank.get))
                  for a, c in complementary(singles, none, COMPLEMENTARY_PAIRS)}
        best_combo = None
        judged = {c.names[0]: c for c in singles}
        for pair in sorted(pairs, key=lambda p: (rank[p[0]], rank[p[1]])):
            c = _combo(p, b, memo, pair, none, floor, settings, wins_needed, judged[pair[0]],
                       noise, judged[pair[1]])
            combos.append(c)
            if c.significant and (best_combo is None or c.gap < best_combo.gap):
                best_combo = c
        while best_combo is not None and len(best_combo.names) < settings.max_effects:
            grown = None
            for x in pool:
                if x.names[0] in best_combo.names:
                    continue
                c = _combo(p, b, memo, (*best_combo.names, x.names[0]), none, floor, settings,
                           wins_needed, best_combo, noise)
                combos.append(c)
                if c.significant and (grown is None or c.gap < grown.gap):
                    grown = c
            if grown is None:
                break
            best_combo = grown
        if best_combo is not None and best_combo.gap < chosen.gap:
            chosen = by_blocks(best_combo, combos, floor)
    ranking = sorted([none, *singles], key=lambda c: c.gap)
    timing = {"singles_s": t_single, "combinations_s": time.perf_counter() - t0 - t_single}
    return Search(ranking, sorted(combos, key=lambda c: c.gap), chosen, best_single, timing)


def other_fold_model(p: Problem, memo: Memo, floor: Floor, name: str):
    """(single, baseline, noise) of effect `name` on the other fold (models.other_fold, set
    up once per recording): within the floor a single is named on the evidence of the whole
    record, each half held out once (a coupling saved 2.96 sd of chance on one half, 3.5 on
    the other, its k_c the same within 1 %)."""
    if memo.fold is None:
        memo.fold = other_fold(p)
    q, b2, memo2 = memo.fold
    return single(q, b2, memo2, name), b2.none, block_noise(q, b2, floor)


def complementary(singles: list[Candidate], none: Candidate, k: int):
    """The k pairs of singles that each lower some held-out block below the baseline's and
    together, block by block the better of the two, leave the least residual energy: effects
    that act in different blocks (friction in the quiet ones, a clip in the loud ones) each
    raise the blocks the other fits, so neither lowers the total gap alone nor is tried in a
    pair by it (a friction and a clip: each won two blocks of four, the clip 0.23 -> 0.08)."""
    helps = [c for c in singles if c.feasible and c.names
             and np.any(c.block_energy < none.block_energy)]
    scored = sorted(((float(np.sum(np.minimum(a.block_energy, c.block_energy))), i, j)
                     for i, a in enumerate(helps) for j, c in enumerate(helps) if i < j))
    return [(helps[i], helps[j]) for _, i, j in scored[:k]]


def by_blocks(best: Candidate, tried: list[Candidate], floor: Floor) -> Candidate:
    """Among the significant combinations of best's size within what noise makes of a gap (the
    floor's threshold above its mean) of best's, the one that leaves less residual than each
    rival in the most held-out blocks (head to head; ties keep the lower gap): effects that
    share a symptom (a coupling and stops both move energy between the leaves, a cubic spring
    and a tone both add lines) part on where they fit, not on one block's outlier."""
    band = floor.threshold - floor.gap_floor
    rivals = [c for c in tried if c.significant and len(c.names) == len(best.names)
              and c.gap <= best.gap + band]
    if len(rivals) < 2:
        return best

    def wins(c: Candidate) -> int:
        return sum(int(np.sum(c.block_energy < o.block_energy)) for o in rivals if o is not c)

    return max(rivals, key=lambda c: (wins(c), -c.gap))


def _combo(p, b, memo, names, none, floor, settings, wins_needed, ref, noise,
           other=None) -> Candidate:
    """names: the best single first; ref: the combination without the last member (for a pair
    the first one); other: a pair's second member alone, which it must also beat. Significant
    against the baseline and against ref (nested); the improvements reported are against the
    baseline."""
    c = combo(p, b, memo, names)
    against_none = judge(c, none, floor, settings.margin_rel, wins_needed, noise)
    against_ref = judge(c, ref, floor, settings.combo_margin_rel, wins_needed, noise,
                        nested=True)
    improvement_diff = (c.improvement_diff_rel if not np.isfinite(floor.diff_floor) else
                        (none.gap_diff - c.gap_diff) / max(none.gap_diff - floor.diff_floor,
                                                           1e-12))
    return replace(
        against_ref, improvement_rel=(none.gap - c.gap) / max(none.gap - floor.gap_floor, 1e-12),
        improvement_diff_rel=improvement_diff,
        significant=(against_ref.significant and against_none.significant
                     and (other is None or c.gap < other.gap)))
