"""Joint inference: every plausible effect fitted together, then backward elimination on held-out data.

Greedy forward selection (:mod:`spikingsim.diagnosis.fit`) lets the first effect that enters
absorb its confounders (fixed patterns, dark current and hot pixels all move the per-pixel rate
distribution; shot and threshold noise both widen the ISIs). This stage runs after it:

1. **Candidates**: the greedy result plus every candidate whose held-out reduction, alone on the
   model, on top of greedy's camera or on top of any camera forward selection held on its way,
   reaches ``MARGINAL`` x the significance threshold at greedy's gap -- the total gap's
   reduction, or that of the terms of its own statistics
   (:func:`~spikingsim.diagnosis.fit.own_statistic_drop`: a true effect can raise the total
   while a confounder is missing) (at most ``MAX_CANDIDATES``, best first; of a general effect
   and its special case only one), plus the model's own fittable effects.
2. **Joint fit** (CMA-ES, the ``cma`` package) of every candidate's ``DiagnosisSpec.joint``
   parameters at once on the fit split, with common random numbers (every evaluation simulates
   with the diagnosis seed, so the objective is a deterministic function of the parameters) and
   the fit split alone (:meth:`Diagnoser.evaluate_fit`: the simulation ends with the fit window).
   Coordinates are log(parameter / start) where the spec says log-scale, else (parameter - start)
   / scale, bounded by each parameter's search range. Start: the better (fit-split gap) of two
   points -- the greedy camera with the other candidates at their first guesses on top of it, and
   the same with them as fitted where they reduced the gap most: alone on the model or on top of a
   camera forward selection held on its way (an effect the greedy one absorbed has a first guess
   near zero on top of it, out of a local search's reach).
3. **Backward elimination** on the held-out split: drop the candidate whose removal raises the
   held-out gap least, while that rise is below the significance threshold at the current gap
   (``Diagnoser.threshold_at``, the rule forward selection uses); twins (``DiagnosisSpec.twin``)
   both below it are decided by their distinguishing statistic on the data no fit used.
4. **Confidence**: per kept effect, the held-out gap rise on its removal in units of the gap's
   noise (sd = threshold / 3) and the relative spread of its parameters in CMA's final search
   distribution; **trade-offs**: pairs of effects whose parameters CMA's final distribution
   correlates (|r| >= ``TRADE_R``), and effects dropped although they were significant alone,
   paired with the kept effect most correlated with them (the data cannot separate them).
5. **Swap test** (:func:`swap_test`): a dropped effect that was significant alone replaces a
   related or correlated kept one where the held-out gap falls beyond the threshold. Where the
   joint camera is no better than greedy's (all candidates on at once can start CMA far worse
   than greedy's camera when greedy's first pick absorbed a true effect), every other candidate
   is swap-tested against each of greedy's effects on greedy's camera (``swapped_on_greedy``).
6. **Nested pairs** (:func:`simplify_nested`, on whichever camera is adopted, greedy's or the joint
   one): a general effect kept beside its special case is replaced by the simplest of the three
   that stays within the noise, and one kept alone by a special case that does (``simplified``);
   twins kept side by side, by the one of them that does (:func:`merge_twins`).
7. **Coordinate refits** (:func:`polish`, before step 6 and again after a replacement there):
   rounds of refitting each kept effect on top of the others where that lowers the fit-split
   gap, the path's point of lowest held-out gap kept (``polished``); after refits, backward
   elimination again, and refits again after it dropped one (``pruned``).
8. **Equivalent curves** (:func:`equivalent_curves`): a general effect kept alone is rewritten
   as all of its special cases together, and those together as it (a display as a nonlinearity
   with a dark current: one curve written two ways); within the noise, the two are reported in
   ``unidentifiable_pairs``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from spikingsim.diagnosis.fit import (Diagnoser, Evaluated, _make, add_or_replace, first_guess, fit_effect,
                                      own_statistic_drop, related, special_cases, twin_discrepancy, twins,
                                      without)
from spikingsim.effects import EFFECTS

# a candidate joins the joint fit when its single-effect held-out reduction reaches this
# fraction of the significance threshold (half: beyond two gap-noise sd, well above what the
# controls' candidates reach against the model, ~1 sd)
MARGINAL = 0.5
SIGMA0 = 0.35          # initial step: 35 % in a log coordinate, 0.35 scales in a linear one
GENERATIONS = 5        # CMA iterations (each one population of fit-split evaluations)
MAX_CANDIDATES = 6     # greedy's picks plus the best others by reduction (the search's dimension)
TRADE_R = 0.8          # |correlation| in CMA's final distribution that marks a trade-off
RESCUE_RATIO = 0.5     # greedy-camera swap test: the other's alone reduction vs greedy's effect's
PRUNE_BAR = 1 / 3      # elimination after the coordinate refits: within one sd of a gap's noise
POLISH_ROUNDS = 4      # coordinate-descent rounds of the refits at most


@dataclass
class Coord:
    """One searched parameter: effect, name, start value, log coordinate or linear scale, bounds."""

    effect: str
    param: str
    v0: float
    log: bool
    scale: float
    lo: float
    hi: float

    def value(self, u: float) -> float:
        v = self.v0 * math.exp(u) if self.log else self.v0 + self.scale * u
        return float(min(max(v, self.lo), self.hi))

    def coord(self, v: float) -> float:
        v = min(max(v, self.lo), self.hi)
        return math.log(v / self.v0) if self.log else (v - self.v0) / self.scale

    def bounds(self) -> tuple[float, float]:
        return self.coord(self.lo), self.coord(self.hi)


def coordinates(start: dict[str, dict[str, float]]) -> list[Coord]:
    """The searched coordinates of a start point ``{effect: params}`` (``DiagnosisSpec.joint``)."""
    out = []
    for name, params in start.items():
        cls = EFFECTS[name]
        spec, bounds = cls.diagnosis, cls.bounds()
        for k in spec.jointly_fitted:
            v0 = float(params[k])
            lo, hi = bounds[k].search_range()
            if spec.log_scale and v0 > 0:
                # a log coordinate spans at most 3 decades either way of the start
                out.append(Coord(name, k, v0, True, 1.0, max(lo, v0 * 1e-3), min(hi, v0 * 1e3)))
            else:
                span = (hi - lo) if math.isfinite(hi - lo) else abs(v0) + 1.0
                out.append(Coord(name, k, v0, False, max(abs(v0), 0.02 * span), lo, hi))
    return out


def camera_at(cam, start: dict[str, dict[str, float]], coords: list[Coord], u: np.ndarray):
    """``cam`` with every effect of ``start`` added (replacing namesakes), at coordinates ``u``."""
    params = {n: dict(p) for n, p in start.items()}
    for c, x in zip(coords, u):
        params[c.effect][c.param] = c.value(float(x))
    for n, p in params.items():
        cam = add_or_replace(cam, _make(n, p))
    return cam, params


def joint_fit(d: Diagnoser, cam, starts: list[dict[str, dict[str, float]]], seed: int,
              log=lambda s: None) -> dict:
    """CMA-ES over the joint parameters of the effects of ``starts[0]`` on top of ``cam``.

    ``starts``: start points (same effects, other values); the best by fit-split gap is CMA's
    mean. Returns ``params`` {effect: params}, ``camera`` (uncalibrated), ``fit_gap`` (best),
    ``fit_gap_start``, ``evaluations``, ``generations``, the final ``stds`` per coordinate
    (relative for log coordinates) and the final ``correlation`` matrix with its ``labels``.
    """
    import cma

    start = starts[0]
    coords = coordinates(start)
    cache: dict[tuple, float] = {}

    def score(u) -> float:
        key = tuple(np.round(u, 6))
        if key not in cache:
            c, _ = camera_at(cam, start, coords, u)
            cache[key] = d.evaluate_fit(c).fit_gap
        return cache[key]

    # a start point is expressed in the coordinates of starts[0]
    us = [np.array([c.coord(s[c.effect][c.param]) for c in coords]) for s in starts]
    f0 = [score(u) for u in us]
    i0 = int(np.argmin(f0))
    x0, best_f, best_u = us[i0], f0[i0], us[i0]
    n = len(coords)
    out = {"coordinates": [f"{c.effect}.{c.param}" for c in coords], "fit_gap_starts": f0,
           "start_chosen": i0, "evaluations": len(us)}
    if n == 0:
        return {**out, "params": start, "fit_gap": best_f, "generations": 0, "stds": [], "correlation": []}
    lo, hi = zip(*(c.bounds() for c in coords))
    x0 = np.clip(x0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    popsize = 6 if n <= 4 else 8
    es = cma.CMAEvolutionStrategy(list(x0), SIGMA0, {
        "bounds": [list(lo), list(hi)], "popsize": popsize, "maxiter": GENERATIONS,
        "seed": int(seed) % (2 ** 31 - 2) + 1, "verbose": -9, "tolfun": 0.05, "tolx": 1e-3})
    gen = 0
    while not es.stop():
        X = es.ask()
        F = [score(np.asarray(x)) for x in X]
        es.tell(X, F)
        gen += 1
        j = int(np.argmin(F))
        if F[j] < best_f:
            best_f, best_u = F[j], np.asarray(X[j])
        log(f"    joint generation {gen}: best fit-split gap {best_f:.2f}")
    out["evaluations"] += gen * popsize
    _, params = camera_at(cam, start, coords, best_u)
    sd = np.asarray(es.result.stds, dtype=np.float64)
    stds = [float(math.expm1(s)) if c.log else float(s * c.scale) for c, s in zip(coords, sd)]
    try:
        corr = np.asarray(es.sm.correlation_matrix, dtype=np.float64)
    except Exception:  # a diagonal-only model offers none
        corr = np.eye(n)
    return {**out, "params": params, "fit_gap": float(best_f), "generations": gen, "stds": stds,
            "correlation": corr.tolist()}


def backward_eliminate(d: Diagnoser, ev: Evaluated, names: list[str], log=lambda s: None, bar: float = 1.0
                       ) -> tuple[Evaluated, list[dict], dict[str, float]]:
    """Drop effects ``names`` from camera ``ev.camera`` while one's removal raises the held-out gap
    by less than ``bar`` x the significance threshold at the current gap.

    Returns the final evaluation, the steps (``name``, ``gap_rise``, ``threshold``,
    ``gap_heldout`` after, ``why``) and the held-out gap rise on removing each kept effect (from
    the final camera for those re-tested last, else from the round that last tested them).
    """
    kept = list(names)
    steps: list[dict] = []
    rises: dict[str, float] = {}
    test = list(names)
    while kept:
        # an effect whose removal was significant stays so when one whose removal was not
        # leaves (it explained nothing the others need): only the weak ones are re-tested
        evs = {n: d.evaluate(without(ev.camera, n)) for n in test}
        rises.update({n: evs[n].eval_gap - ev.eval_gap for n in test})
        thr = bar * d.threshold_at(ev.eval_gap)
        weak = sorted((n for n in test if rises[n] <= thr), key=rises.get)
        if not weak:
            break
        drop, why = weak[0], "its removal raises the held-out gap least, within the noise"
        pairs = twins()
        for other in weak[1:]:
            stat = pairs.get((drop, other)) or pairs.get((other, drop))
            if stat:
                # both removable: keep the twin whose camera matches the distinguishing statistic
                da, db = twin_discrepancy(d, evs[drop], stat), twin_discrepancy(d, evs[other], stat)
                if db < da:
                    drop = other
                why = (f"twin of {other if drop != other else weak[0]}, both removable within the noise; "
                       f"decided by {stat} on the data no fit used")
                break
        steps.append({"name": drop, "gap_rise": rises[drop], "threshold": thr,
                      "gap_heldout": evs[drop].eval_gap, "why": why})
        log(f"  eliminate {drop}: held-out gap rise {rises[drop]:+.2f} <= {thr:.2f} -> {evs[drop].eval_gap:.2f}")
        ev = evs[drop]
        kept.remove(drop)
        rises.pop(drop)
        test = [n for n in weak if n != drop]
    return ev, steps, rises


SWAP_R = 0.5  # |correlation| in CMA's final distribution beyond which a dropped effect is swap-tested


def swap_test(d: Diagnoser, final: Evaluated, kept: list[str], dropped: list[str], single: dict,
              max_corr, pairs: list[dict], log=lambda s: None, absorbers: dict[str, list[str]] | None = None
              ) -> tuple[Evaluated, list[str], list[dict]]:
    """Elimination keeps whichever of two confounded effects the joint fit leaned on; test the other.

    For each dropped effect ``a`` that reduced the model's gap significantly alone, and each kept
    effect ``b`` related to it (:func:`related`) or correlated with it in the joint fit (|r| >=
    ``SWAP_R``) -- or, where ``absorbers`` is given, each kept effect listed for it there (greedy's
    effects, one of which may have absorbed it): the camera with ``b`` replaced by ``a`` (``a``
    fitted on top of the camera without ``b``) is scored on the held-out split. Beyond the threshold better: swap. Within the
    noise: the pair is not separable by the gap (appended to ``pairs``); twins are then decided by
    their distinguishing statistic on the data no fit used. In place on ``pairs``; returns the
    final evaluation, the kept effects and the swaps made.
    """
    swaps = []
    for a in dropped:
        if a not in single or not single[a]["significant"]:
            continue
        partners = ([k for k in kept if k in absorbers.get(a, ())] if absorbers is not None
                    else [k for k in kept if related(a, k) or max_corr(a, k) >= SWAP_R])
        for b in partners:
            if b not in kept or a in kept:
                continue
            rest = d.evaluate(without(final.camera, b))
            params, ev = fit_effect(d, rest, a)
            # the incumbent refitted on the same rest: its parameters were fitted before some of
            # the others entered (a shot noise fitted before the flicker carries the flicker's ISI
            # spread: 123 photons/spike for a true 224), and a stale incumbent loses to any fresh
            # challenger. Its refit is kept where fit-split and held-out gaps both fall.
            _, inc = fit_effect(d, rest, b)
            if inc.fit_gap < final.fit_gap and inc.eval_gap < final.eval_gap:
                log(f"  swap test: {b} refitted on top of the others: held-out gap {inc.eval_gap:.2f} "
                    f"vs {final.eval_gap:.2f}")
                final = inc
            diff = ev.eval_gap - final.eval_gap
            thr = d.threshold_at(max(ev.eval_gap, final.eval_gap))
            why = related(a, b)
            swap = diff < -thr
            note = f"{a} in place of {b}: held-out gap {ev.eval_gap:.2f} vs {final.eval_gap:.2f}"
            if not swap and abs(diff) <= thr:
                pairs.append({"effects": [b, a], "correlation": max_corr(a, b),
                              "why": f"{note}, within the noise ({thr:.2f})" + (f"; {why}" if why else "")})
                stat = twins().get((a, b)) or twins().get((b, a))
                if stat:
                    da, db = twin_discrepancy(d, ev, stat), twin_discrepancy(d, final, stat)
                    swap = da < db
                    note += f"; {stat} on the data no fit used: mean z^2 {a} {da:.2f}, {b} {db:.2f}"
            log(f"  swap test {note} -> {'swap' if swap else 'keep'}")
            if swap:
                swaps.append({"add": a, "remove": b, "params": params, "why": note})
                final = ev
                kept = [a if k == b else k for k in kept]
    return final, kept, swaps


def refit_direct(d: Diagnoser, cam, names: list[str]) -> tuple[object, dict[str, dict]]:
    """Effects of ``names`` whose first guess is itself the fit (no joint coordinates, e.g. a
    fixed pattern's sigma from the residual's variance) re-estimated on top of ``cam``, which now
    explains what confounded their first estimate. Returns the camera and their new parameters."""
    direct = [n for n in names if not EFFECTS[n].diagnosis.jointly_fitted]
    out = {}
    if direct:
        evf = d.evaluate_fit(cam)
        for n in direct:
            out[n] = first_guess(d, evf, n)
            cam = add_or_replace(cam, _make(n, out[n]))
    return cam, out


def simplify_nested(d: Diagnoser, final: Evaluated, kept: list[str], log=lambda s: None,
                    protected: list[str] = ()) -> tuple[Evaluated, list[str], list[dict]]:
    """A general effect kept beside one of its special cases is a more general curve than either
    (a display of gamma g with a ``nonlinearity`` of gamma 1 / g is a display black level, i.e. a
    ``dark_current`` on a linear base): replace the two by one of the three, fitted on top of the
    rest of the camera (with the others' first guesses redone on top where that scores better: a
    fixed pattern's relative spread depends on the offset beside it), where the held-out gap stays
    within the threshold of the pair's; special cases first (the simpler explanation; the lower gap
    of them first), then the general one. A general effect kept alone is replaced by one of its
    special cases on the same rule (the simpler explanation within the noise; its own fit can also
    land far from the special case it contains: a display fitted to a blurred gamma curve held
    3x the gap of a nonlinearity fitted in its place).
    ``protected``: the model's own effects, never replaced here. Returns the final evaluation, the
    kept effects and the replacements made (``remove``, ``add``, ``params``, ``why``)."""
    steps = []
    for g in [n for n in kept if special_cases(n)]:
        inner = [n for n in kept if n in special_cases(g)]
        if g not in kept or any(n in protected for n in [g] + inner):
            continue
        rest = final.camera
        for n in [g] + inner:
            rest = without(rest, n)
        rest_ev = d.evaluate(rest)
        others = [n for n in kept if n not in [g] + inner]

        def replaced(a):  # a fitted in place of the pair; the others' first guesses redone on top
            params, ev = fit_effect(d, rest_ev, a)
            if others:
                evf, cam = d.evaluate_fit(ev.camera), ev.camera
                for n in others:
                    cam = add_or_replace(cam, _make(n, first_guess(d, evf, n)))
                ev2 = d.evaluate(cam)
                if ev2.eval_gap < ev.eval_gap:
                    ev = ev2
            return a, params, ev
        tries = sorted((replaced(a) for a in special_cases(g)), key=lambda t: t[2].eval_gap)
        if inner:  # (kept alone, the general effect is itself the last resort)
            tries.append(replaced(g))
        thr = d.threshold_at(final.eval_gap)
        for a, params, ev in tries:
            note = (f"{a} alone in place of {', '.join([g] + inner)}: held-out gap {ev.eval_gap:.2f} "
                    f"vs {final.eval_gap:.2f} (threshold {thr:.2f})")
            if ev.eval_gap - final.eval_gap <= thr:
                log(f"  simplify {note} -> replace")
                steps.append({"remove": [g] + inner, "add": a, "params": params, "why": note})
                kept = [n for n in kept if n not in [g] + inner] + [a]
                final = ev
                break
            log(f"  simplify {note} -> keep")
    return final, kept, steps


def merge_twins(d: Diagnoser, final: Evaluated, kept: list[str], log=lambda s: None,
                protected: list[str] = ()) -> tuple[Evaluated, list[str], list[dict]]:
    """Twins kept side by side (``DiagnosisSpec.twin``: shot and threshold noise both widen the
    ISIs; dark current and dark spikes both light dark pixels) can share what one of them
    explains: backward elimination removes one without refitting the other, so neither removal
    passes its test (a recording with shot noise of 224 photo-events per spike kept shot noise at
    343 beside a threshold noise of 0.040). Each twin is fitted alone on top of the rest of the
    camera; the better one replaces the pair where the held-out gap stays within the threshold of
    the pair's (the simpler explanation), and where both do, the one whose distinguishing
    statistic on the data no fit used is closer. ``protected``: the model's own effects, never
    replaced. Returns the final evaluation, the kept effects and the replacements made
    (``remove``, ``add``, ``params``, ``why``, as :func:`simplify_nested`)."""
    steps = []
    for (a, b), stat in twins().items():
        if a not in kept or b not in kept or a in protected or b in protected:
            continue
        rest_ev = d.evaluate(without(without(final.camera, a), b))
        tries = [(n, *fit_effect(d, rest_ev, n)) for n in (a, b)]
        thr = d.threshold_at(final.eval_gap)
        ok = [t for t in tries if t[2].eval_gap - final.eval_gap <= thr]
        notes = ", ".join(f"{n} alone {ev.eval_gap:.2f}" for n, _, ev in tries)
        note = f"twins {a} and {b} ({final.eval_gap:.2f} together): {notes} (threshold {thr:.2f})"
        if not ok:
            log(f"  merge {note} -> keep both")
            continue
        if len(ok) == 2:
            disc = {n: twin_discrepancy(d, ev, stat) for n, _, ev in ok}
            ok.sort(key=lambda t: disc[t[0]])
            note += f"; {stat} on the data no fit used: " + ", ".join(f"{n} {v:.2f}" for n, v in disc.items())
        n, params, ev = ok[0]
        log(f"  merge {note} -> {n}")
        steps.append({"remove": [a, b], "add": n, "params": params, "why": note})
        kept = [k for k in kept if k not in (a, b)] + [n]
        final = ev
    return final, kept, steps


def equivalent_curves(d: Diagnoser, final: Evaluated, kept: list[str], log=lambda s: None,
                      protected: list[str] = ()) -> list[dict]:
    """A general effect and all of its special cases together can be one curve written two ways
    (a display is a nonlinearity with a dark current, :meth:`Display.as_special_cases
    <spikingsim.effects.display.Display.as_special_cases>`): where the camera keeps one of the
    two, the effect's own rewrite into the other (``as_special_cases`` /
    ``from_special_cases``) is simulated at its calibrated gain, and a held-out gap within the
    threshold of the camera's is reported as not separable: the data cannot say which it is (the
    compound study's case 37 of seed 20261253 kept a display for a dark current with a
    nonlinearity, at the null gap). The rewrite is exact up to what the two do not share (a dark
    current's per-pixel spread, a flicker the nonlinearity bends, a gain pattern that scales a
    display's black level), so a gap that moves by more
    than the threshold says the data can tell them apart. A rewrite, not a refit: fitting the
    other form effect by effect stalls (a nonlinearity fitted first absorbs part of the offset
    the dark current would take: held-out gap 25.5 against the display's 7.4 on the test's data).
    The selection is left as it is (the two have as many free parameters). ``protected``: the
    model's own effects, never tested. Returns ``unidentifiable_pairs`` entries (``effects``: the
    kept ones first)."""
    out = []
    for g, cls in EFFECTS.items():
        inner = list(special_cases(g))
        if len(inner) < 2 or any(n in protected for n in [g] + inner):
            continue
        if g in kept and not any(n in kept for n in inner):
            remove, add = [g], inner
            other = final.camera.effect(g).as_special_cases(final.camera)
        elif g not in kept and all(n in kept for n in inner):
            remove, add = inner, [g]
            other = cls.from_special_cases(final.camera)
        else:
            continue
        if other is None:
            continue
        ev = d.evaluate(other)
        thr = d.threshold_at(final.eval_gap)
        note = (f"{' + '.join(add)} in place of {' + '.join(remove)}: held-out gap {ev.eval_gap:.2f} "
                f"vs {final.eval_gap:.2f}")
        same = abs(ev.eval_gap - final.eval_gap) <= thr
        log(f"  equivalent curve: {note} (threshold {thr:.2f}) -> {'not separable' if same else 'separable'}")
        if same:
            out.append({"effects": remove + add, "correlation": None,
                        "why": f"{note}, within the noise ({thr:.2f}); one curve written two ways"})
    return out


def polish(d: Diagnoser, final: Evaluated, kept: list[str], log=lambda s: None,
           protected: list[str] = ()) -> tuple[Evaluated, list[str], list[dict], list[dict]]:
    """Coordinate descent over the kept effects (:func:`refit_descent`), and after a descent that
    moved any, backward elimination again (:func:`backward_eliminate`) and, where it dropped one,
    another descent -- until a descent moves nothing or nothing is dropped.

    The joint search's elimination tests each removal with the others as CMA left them; once
    they are refitted, one can turn out to have stood in for another's misfit (a blur behind a
    display's gamma joined the joint fit at sigma 1.0 beside the gain, hot-pixel and row and
    column patterns forward selection had taken in its place: the gain pattern's removal cost
    +1.55 once the blur was refitted, the column pattern's -0.37 once it was refitted again).
    These eliminations test the survivors of one on the same held-out data again, so they drop an
    effect only within one standard deviation of a gap's noise (``PRUNE_BAR`` x the threshold):
    at the full threshold a true 96 Hz flicker whose removal cost +4.30 of 5.00 left instead of
    the display and gain pattern standing in for a nonlinearity beside it (case 3 of compound
    seed 20261281).
    Returns the final evaluation, the effects kept, the refits kept (``effect``, ``params``,
    ``fit_gap`` before and after, ``gap_heldout`` after) and the eliminations (as
    :func:`backward_eliminate` reports them).
    """
    final, refits = refit_descent(d, final, kept, log, protected)
    pruned: list[dict] = []
    last = refits
    while last:
        free = [n for n in kept if n not in protected]
        final, steps, _ = backward_eliminate(d, final, free, log, bar=PRUNE_BAR)
        if not steps:
            break
        pruned += steps
        kept = [n for n in kept if n not in {x["name"] for x in steps}]
        final, last = refit_descent(d, final, kept, log, protected)
        refits += last
    return final, kept, refits, pruned


def refit_descent(d: Diagnoser, final: Evaluated, kept: list[str], log=lambda s: None,
                  protected: list[str] = ()) -> tuple[Evaluated, list[dict]]:
    """Coordinate descent over the kept effects: rounds in which each is refitted
    (:func:`fit_effect`: its first guess and grid) on top of the camera without it, a refit taken
    where it lowers the fit-split gap (the parameters are fitted on the fit split), for up to
    ``POLISH_ROUNDS`` rounds or until a round takes none; the result is the point of that path
    with the lowest held-out gap (the start where none is lower).

    Forward selection fits each effect on top of those selected before it, so an effect fitted
    early carries part of what the later ones explain (a blur's width absorbs part of a
    nonlinearity's curve, a dark-spike rate part of a threshold noise), and the joint search's
    few generations need not undo that. Two effects that each bias the other's fit need several
    rounds, and the path can pass a point of higher held-out gap on the way: a display of gamma
    1.94 behind a 1.40 px blur, the blur first fitted alone at 1.0 (refitted in turn, the pair
    alone overshoots each time: blur 1.0 -> 1.625 -> 1.2 -> 1.4). With a column pattern beside
    them the held-out gap went 30.6 -> 19.7 -> 20.7 -> 14.1 -> 13.1 -> 4.9 (blur, display, blur,
    display, column; the truth's 4.7), where a rule refusing any refit that raises the held-out
    gap stopped at 19.7.
    Choosing the path's point by the held-out gap keeps the fit split's noise out (a fit-split
    descent alone overfits: 17.99 -> 14.85 -> 18.49 on a dark-spike, flicker and nonlinearity
    camera; on the tuning seed's compound study, a lower fit-split gap alone made 21 of 73
    held-out gaps worse and 19 better).
    ``protected``: the model's own effects, left as they are. Returns the chosen evaluation and
    the refits that lead to it (``effect``, ``params``, ``fit_gap`` before and after,
    ``gap_heldout`` after).
    """
    best, best_steps = final, []
    steps: list[dict] = []
    for _ in range(POLISH_ROUNDS):
        moved = False
        for n in kept:  # (kept: effects with a fitter, as simplify_nested leaves them)
            if n in protected:
                continue
            rest = d.evaluate_fit(without(final.camera, n))  # a first guess reads the fit split only
            params, ev = fit_effect(d, rest, n)
            take = ev.fit_gap < final.fit_gap
            log(f"  polish {n}: fit-split gap {ev.fit_gap:.2f} vs {final.fit_gap:.2f} (held-out "
                f"{ev.eval_gap:.2f} vs {final.eval_gap:.2f}) -> {'refit' if take else 'keep'}")
            if take:
                steps.append({"effect": n, "params": params, "fit_gap_before": final.fit_gap,
                              "fit_gap": ev.fit_gap, "gap_heldout": ev.eval_gap})
                final, moved = ev, True
                if final.eval_gap < best.eval_gap:
                    best, best_steps = final, list(steps)
        if not moved:
            break
    if best_steps != steps:
        log(f"  polish: the path's lowest held-out gap {best.eval_gap:.2f} after {len(best_steps)} of "
            f"{len(steps)} refits")
    return best, best_steps


def choose_candidates(best_red: dict[str, float], greedy_add: list[str], marginal: float,
                      threshold: float) -> list[str]:
    """The effects the joint fit searches over: greedy's picks, then the others by decreasing best
    reduction ``best_red`` (held-out gap units) from ``marginal`` up, at most MAX_CANDIDATES.

    A general effect and its special case together are a more general curve than either (display
    gamma g then nonlinearity 1/g: an offset curve) and trade off against any rate-curve side
    effect of the others, so only one of them enters: the one greedy took, else the special case
    unless the general one reduces the gap more by beyond ``threshold`` -- whichever of the two
    comes first in the ranking.
    """
    cands = list(greedy_add)
    for n in sorted(best_red, key=lambda n: -best_red[n]):
        if n in cands or best_red[n] < marginal or len(cands) >= MAX_CANDIDATES:
            continue
        nested = [c for c in cands if c in special_cases(n) or n in special_cases(c)]
        if nested:
            c = nested[0]
            general, special = (n, c) if c in special_cases(n) else (c, n)
            keep_general = best_red[general] - best_red[special] > threshold
            # skip n when greedy took c, or when the one already in is the one to keep
            if c in greedy_add or keep_general == (c == general):
                continue
            cands.remove(c)
        cands.append(n)
    return cands


def run_joint(d: Diagnoser, greedy: Evaluated, results: list[dict], selected: list[dict],
              seen: dict[str, dict], log=lambda s: None) -> dict:
    """The joint stage on top of the greedy result (see the module docstring).

    ``results``: the single-effect fits on the model (``name``, ``params``, ``gap_reduction``,
    ``significant``); ``selected``: greedy's steps; ``seen``: per candidate, the largest held-out
    reduction on any camera forward selection held, the model and greedy's final camera included
    (``gap_reduction``, ``params`` there, ``own``: the largest fall of its own statistics' terms,
    :func:`~spikingsim.diagnosis.fit.own_statistic_drop`). Returns ``camera_ev`` (the final
    evaluation), ``selected`` (adds and removes, most important first) and the report fields.
    """
    t0 = time.time()
    model_names = [e.name for e in d.model.effects]
    greedy_add = [s["name"] for s in selected if s["action"] == "add"]
    removed = [s["name"] for s in selected if s["action"] == "remove"]
    # at the greedy camera's gap: the model-level threshold grows with a large model gap and
    # would shut out an effect a confounder hid (flicker at its true depth against a model
    # without noise: +3.4 alone, +45 on top of the noise effects)
    marginal = MARGINAL * d.threshold_at(greedy.eval_gap)
    # an effect also qualifies by its own signature: the reduction of its DiagnosisSpec statistic's
    # term of the gap. Adding a true effect can raise the total while a confounder is missing (a
    # dim monitor's display black level lights the dark pixels, whose ISI regularity then exposes
    # the missing flicker: rate_curve 79.7 -> 6.0, isi_cv 110.7 -> 1056.6, total 762 -> 2321); the
    # joint fit is where the two meet.
    own_red = {n: b["own"] for n, b in seen.items() if b["own"] > -math.inf}
    best_red = {n: max(b["gap_reduction"], b["own"]) for n, b in seen.items()}
    cands = choose_candidates(best_red, greedy_add, marginal, d.threshold_at(greedy.eval_gap))
    own = [n for n in model_names if n not in removed and EFFECTS[n].diagnosis is not None]
    names = cands + own
    info = {"method": "joint", "candidates": cands, "model_effects_refitted": own,
            "marginal_reduction": marginal, "own_statistic_reductions": own_red}
    if not names:
        return {**info, "camera_ev": greedy, "selected": list(selected), "elimination": [],
                "confidence": {}, "unidentifiable_pairs": [], "seconds": time.time() - t0}
    single = {r["name"]: r for r in results}
    cur = greedy.camera
    # start A: greedy's effects as fitted, the rest at their first guesses on top of greedy
    # start B: the rest as fitted where they reduced the gap most (alone on the model, or on top of
    # a camera forward selection held on its way)
    sa, sb = {}, {}
    for n in names:
        e = cur.effect(n)
        if e is not None:
            p = {k: float(v) for k, v in e.to_dict().items() if k != "name"}
            sa[n] = sb[n] = p
        else:
            sa[n], _ = fit_effect(d, greedy, n, refine=False)
            sb[n] = dict(seen[n]["params"])
    starts = [sa] if sa == sb else [sa, sb]
    jf = joint_fit(d, cur, starts, d.seed, log)
    cam = cur
    for n, p in jf["params"].items():
        cam = add_or_replace(cam, _make(n, p))
    cam, direct = refit_direct(d, cam, names)
    jf["params"].update(direct)
    ev = d.evaluate(cam)
    log(f"  joint fit of {names}: fit-split gap {min(jf['fit_gap_starts']):.2f} -> {jf['fit_gap']:.2f}, "
        f"held-out {ev.eval_gap:.2f} ({jf['evaluations']} evaluations)")
    final, steps, rises = backward_eliminate(d, ev, names, log)
    kept = [n for n in names if n not in {s["name"] for s in steps}]
    labels = jf["coordinates"]
    corr = np.asarray(jf["correlation"]) if jf["correlation"] else np.zeros((0, 0))
    eff_of = [lab.split(".")[0] for lab in labels]

    def max_corr(a: str, b: str) -> float:
        ia = [i for i, e in enumerate(eff_of) if e == a]
        ib = [i for i, e in enumerate(eff_of) if e == b]
        return max((abs(float(corr[i, j])) for i in ia for j in ib), default=0.0)

    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            r = max_corr(a, b)
            if r >= TRADE_R:
                pairs.append({"effects": [a, b], "correlation": r,
                              "why": "their parameters trade off in the joint fit's final distribution"})
    final, kept, swaps = swap_test(d, final, kept, [s["name"] for s in steps], single, max_corr, pairs, log)
    rescue: list[dict] = []
    if final.eval_gap >= greedy.eval_gap and greedy_add:
        # the joint search did not beat greedy: all candidates on at once over-count what greedy's
        # first picks absorbed (a flicker on top of the shot noise standing in for it doubles the
        # ISI spread: a start 4x worse than greedy's camera). Swap-test the other candidates
        # against greedy's effects on greedy's own camera instead, in the pairs where the other
        # could have been greedy's pick: alone on the model it reduced the gap by at least
        # RESCUE_RATIO of what greedy's effect did (flicker +91 vs shot noise +123); twins and
        # special cases were already told apart in forward selection's tie-break.
        red = {n: r["gap_reduction"] for n, r in single.items()}
        others = [n for n in cands if n not in greedy_add]
        absorbers = {a: [b for b in greedy_add if red.get(a, -math.inf) >= RESCUE_RATIO * red.get(b, math.inf)
                         and not related(a, b)] for a in others}
        others = [a for a in others if absorbers[a]]
        gev, gkept, rescue = swap_test(d, greedy, list(greedy_add), others, single, lambda a, b: 0.0, pairs,
                                       log, absorbers=absorbers)
        if rescue:
            final, kept, swaps, steps = gev, gkept + own, rescue, []
    if swaps:
        rises = {n: d.evaluate(without(final.camera, n)).eval_gap - final.eval_gap for n in kept}
    sd_gap = d.threshold_at(final.eval_gap) / 3.0
    conf = {}
    for n in kept:
        idx = [i for i, e in enumerate(eff_of) if e == n]
        conf[n] = {"heldout_gap_rise_if_removed": rises.get(n), "z": rises.get(n, 0.0) / sd_gap if sd_gap > 0 else None,
                   "param_spread": {labels[i].split(".", 1)[1]: jf["stds"][i] for i in idx},
                   "param_spread_meaning": "sd in CMA's final search distribution (relative for log-scale "
                                           "parameters, in the parameter's units otherwise)"}
    # the kept effects, most important first; the model's own effects that were dropped are removals
    new_sel = [dict(s) for s in selected if s["action"] == "remove"]
    for s in steps:
        if s["name"] in own:
            new_sel.append({"name": s["name"], "action": "remove", "gap_heldout": s["gap_heldout"]})
    for n in sorted((n for n in kept if n not in own), key=lambda n: -rises.get(n, 0.0)):
        e = final.camera.effect(n)
        new_sel.append({"name": n, "action": "add",
                        "params": {k: float(v) for k, v in e.to_dict().items() if k != "name"},
                        "gap_heldout": final.eval_gap})
    return {**info, "camera_ev": final, "selected": new_sel,
            "fit": {k: jf[k] for k in ("coordinates", "fit_gap_starts", "start_chosen", "fit_gap",
                                       "evaluations", "generations", "stds", "correlation")},
            "gap_heldout_after_fit": ev.eval_gap, "elimination": steps, "swaps": swaps,
            "swapped_on_greedy": bool(rescue), "confidence": conf,
            "unidentifiable_pairs": pairs, "seconds": time.time() - t0}
