"""Entry points of the PDM scorer: PDMS (NAVSIM v1.1) and EPDMS (NAVSIM v2) of N candidate trajectories.

``score_candidates`` interpolates and simulates the PDM-Closed reference, the N candidates (and, for v2
original scenes, the human) in one simulator call, evaluates every proposal's pair-independent sub-scores once
(NC, DAC, DDC, TTC, C / TLC, LK, HC, progress), and then forms each candidate's EP and score exactly as the
official evaluation does for its own [reference, candidate] pair (navsim-reference.md 2.1, 2.11, 3.2-3.4).
Nothing is normalised across the N candidates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.contract import N_POSES, POSE_DIM
from scenes.metric_cache import MetricCache
from scenes.vehicle import STATE_DIM
from scoring import metrics as M
from scoring.collisions import ObservationGeometry, build_observation_geometry
from scoring.comfort import ComfortResult
from scoring.config import METRICS, V2_FILTERED, ScorerConfig, config_for
from scoring.geometry import EgoAreas, MapIndex, ego_coords, ego_areas, polygons_from_corners
from scoring.lane_keeping import LaneKeeping
from scoring.progress import centerline_string


class ScoringError(ValueError):
    """A scene or trajectory that cannot be scored (never turned into a silent 0)."""


# ----------------------------------------------------------------------------------------------- scene


@dataclass(frozen=True, eq=False)
class PreparedScene:
    """Scene geometry the scorer needs, built once per call from a metric cache."""

    cache: MetricCache
    config: ScorerConfig
    map_index: MapIndex
    centerline: object  # shapely LineString
    observation: ObservationGeometry
    removed_tokens: tuple[str, ...]  # v2 log replay: tracks overlapping the ego at t0
    history: np.ndarray  # (H, 11) v2 HC past states (empty when there is no past)


def prepare_scene(cache: MetricCache, config: ScorerConfig) -> PreparedScene:
    """Map index, centerline, observation polygons (v2: t0 overlaps removed) and HC history of one scene."""
    obs = build_observation_geometry(cache.observation, cache.red_lights, cache.map_polygons,
                                     config.observation_steps, config.collision_stopped_speed)
    removed: tuple[str, ...] = ()
    if config.log_replay_remove_t0_overlaps:
        ego0 = polygons_from_corners(ego_coords(cache.ego_state))
        obs, removed = M.remove_t0_overlaps(obs, ego0)
    history = M.history_states(cache.past_trajectory, config.dt_s) if config.is_v2 else np.zeros((0, STATE_DIM))
    return PreparedScene(cache, config, MapIndex(cache.map_polygons), centerline_string(cache.centerline), obs,
                         removed, history)


# ----------------------------------------------------------------------------------------------- proposals


@dataclass(frozen=True, eq=False)
class ProposalMetrics:
    """Pair-independent results of P simulated proposals (arrays have P rows)."""

    states: np.ndarray  # (P, T, 11)
    coords: np.ndarray  # (P, T, 5, 2) corners FL, RL, RR, FR and centre
    areas: EgoAreas
    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ddc_window_m: np.ndarray
    ttc: np.ndarray
    progress_m: np.ndarray
    collision_step: np.ndarray  # first at-fault collision step, NO_STEP if none
    ttc_step: np.ndarray  # first TTC violation step, NO_STEP if none
    comfort: ComfortResult | None  # v1.1 C
    tlc: np.ndarray | None = None  # v2
    red_light_steps: list[list[int]] | None = None  # v2
    lane_keeping: LaneKeeping | None = None  # v2
    history_comfort: ComfortResult | None = None  # v2 HC

    def multiplier(self, config: ScorerConfig) -> np.ndarray:
        """Product of the multiplicative metrics: NC * DAC (v1.1) or NC * DAC * DDC * TLC (v2)."""
        if config.is_v2:
            return M.v2_multiplier(self.nc, self.dac, self.ddc, self.tlc)
        return self.nc * self.dac

    def subscores(self, config: ScorerConfig) -> dict[str, np.ndarray]:
        """Pair-independent sub-scores by official column name (EP excluded)."""
        out = {"NC": self.nc, "DAC": self.dac, "DDC": self.ddc, "TTC": self.ttc}
        if config.is_v2:
            out.update(TLC=self.tlc, LK=self.lane_keeping.score, HC=self.history_comfort.score)
        else:
            out["C"] = self.comfort.score
        return out


def evaluate_proposals(scene: PreparedScene, states: np.ndarray, with_history: bool = True,
                       detailed: bool = True) -> ProposalMetrics:
    """Every pair-independent sub-score of (P, T, 11) simulated states in one vectorised pass.

    ``with_history`` = False scores without a past (the v2 human is scored so, giving HC = 1). ``detailed``
    = False records only the first red-light overlap step of each proposal (TLC itself is unchanged).
    """
    cfg = scene.config
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 3 or states.shape[1:] != (cfg.num_states, STATE_DIM):
        raise ScoringError(f"simulated states have shape {states.shape}, expected (P, {cfg.num_states}, {STATE_DIM})")
    if not np.all(np.isfinite(states)):
        raise ScoringError("simulated states contain non-finite values")
    coords = ego_coords(states)
    areas = ego_areas(coords, states, scene.map_index, scene.cache.route_lane_ids)
    nc, collision_step = M.no_at_fault_collisions(states, coords, areas, scene.observation, cfg)
    ttc, ttc_step = M.time_to_collision(states, coords, areas, scene.observation, cfg)
    dac = M.drivable_area_compliance(areas.non_drivable_area)
    skip = areas.center_in_intersection if cfg.ddc_skip_intersection else None
    ddc_window = M.ddc_window_max(coords, areas.oncoming_traffic, cfg.ddc_window_steps, skip)
    ddc = M.ddc_score(ddc_window, cfg.ddc_compliance_threshold, cfg.ddc_violation_threshold)
    progress = M.raw_progress(coords, scene.centerline)
    common = dict(states=states, coords=coords, areas=areas, nc=nc, dac=dac, ddc=ddc, ddc_window_m=ddc_window,
                  ttc=ttc, progress_m=progress, collision_step=collision_step, ttc_step=ttc_step)
    if not cfg.is_v2:
        c = M.comfort(states, cfg.dt_s, cfg.comfort, cfg.comfort_bounds)
        return ProposalMetrics(comfort=c, **common)
    tlc, red_steps = M.traffic_light_compliance(coords, scene.observation, all_steps=detailed)
    lk = M.lane_keeping(coords, scene.cache.centerline, areas.center_in_intersection, cfg.lk_max_lateral_deviation,
                        cfg.lk_max_steps)
    history = scene.history if with_history else scene.history[:0]
    hc = M.history_comfort(states, history, cfg.dt_s, cfg.comfort, cfg.comfort_bounds)
    return ProposalMetrics(comfort=None, tlc=tlc, red_light_steps=red_steps, lane_keeping=lk, history_comfort=hc,
                           **common)


# ----------------------------------------------------------------------------------------------- result


@dataclass(frozen=True, eq=False)
class ScoreResult:
    """Scores of N candidates in one scene; every array has N rows, in candidate order.

    ``subscores`` are the official result columns (v2: after the human filter); ``score`` is PDMS (v1.1) or
    EPDMS (v2, with EC where a previous frame was given, otherwise EC = NaN and the divisor is 14).
    Step fields hold the first step of an event or NO_STEP (-1).
    """

    metric: str
    score: np.ndarray
    subscores: dict[str, np.ndarray]
    progress_m: np.ndarray  # raw progress (before multipliers)
    ep_max_progress_m: np.ndarray  # pair maximum of progress * multipliers
    ep_normalised: np.ndarray  # bool: pair maximum > 5 m
    multiplicative_prod: np.ndarray  # product of the multiplicative sub-scores (v2: after the filter)
    at_fault_collision_step: np.ndarray
    ttc_violation_step: np.ndarray
    reference_subscores: dict[str, float]  # pair-independent sub-scores of the PDM-Closed reference
    reference_progress_m: float
    reference_ep: np.ndarray  # the reference's EP in each candidate's pair
    reference_score: np.ndarray  # the reference's score in each candidate's pair (v2: EC dropped)
    lane_keeping_fail_step: np.ndarray | None = None  # v2
    score_without_ec: np.ndarray | None = None  # v2: EPDMS with divisor 14
    subscores_before_filter: dict[str, np.ndarray] | None = None  # v2
    overridden: tuple[tuple[str, ...], ...] = ()  # v2: per candidate, the columns the human filter set to 1
    human_subscores: dict[str, float] | None = None  # v2 original scenes
    removed_tokens: tuple[str, ...] = ()  # v2 log replay removals
    candidate_states: np.ndarray | None = None  # (N, 41, 11) if kept
    reference_states: np.ndarray | None = None  # (41, 11) if kept
    human_states: np.ndarray | None = None  # (41, 11) if kept and simulated
    details: ProposalMetrics | None = None  # proposals [reference, candidates..., human], if kept

    @property
    def num_candidates(self) -> int:
        return len(self.score)

    def to_rows(self, names: list[str] | None = None, token: str | None = None) -> list[dict]:
        """One flat dict per candidate (CSV-ready): metric, token, candidate, sub-scores, score, progress, steps."""
        names = names if names is not None else [str(i) for i in range(self.num_candidates)]
        if len(names) != self.num_candidates:
            raise ValueError(f"{len(names)} names for {self.num_candidates} candidates")
        rows = []
        for i, name in enumerate(names):
            row: dict = {"metric": self.metric, "token": token, "candidate": name}
            row.update({k: float(v[i]) for k, v in self.subscores.items()})
            row["score"] = float(self.score[i])
            if self.score_without_ec is not None:
                row["score_without_ec"] = float(self.score_without_ec[i])
            row["progress_m"] = float(self.progress_m[i])
            row["ep_max_progress_m"] = float(self.ep_max_progress_m[i])
            row["at_fault_collision_step"] = int(self.at_fault_collision_step[i])
            row["ttc_violation_step"] = int(self.ttc_violation_step[i])
            if self.lane_keeping_fail_step is not None:
                row["lane_keeping_fail_step"] = int(self.lane_keeping_fail_step[i])
            if self.overridden:
                row["overridden"] = ";".join(self.overridden[i])
            rows.append(row)
        return rows


def _row(values: dict[str, np.ndarray], i: int) -> dict[str, float]:
    return {k: float(v[i]) for k, v in values.items()}


@dataclass(frozen=True, eq=False)
class _Pairs:
    """Every proposal evaluated once (row 0 the reference, rows 1..N the candidates, then the v2 human) and the
    EP of each [reference, candidate] pair (ref 2.9 / 3.1): what the v1.1 and v2 aggregations share."""

    proposals: ProposalMetrics
    multiplier: np.ndarray  # (P,) product of the multiplicative metrics of every proposal
    subscores: dict[str, np.ndarray]  # (P,) pair-independent sub-scores of every proposal
    ep: np.ndarray  # (N,) each candidate's EP in its pair
    reference_ep: np.ndarray  # (N,) the reference's EP in each pair
    best_progress_m: np.ndarray  # (N,) pair maximum of progress * multipliers
    normalised: np.ndarray  # (N,) bool: that maximum exceeds the progress threshold

    @property
    def candidates(self) -> np.ndarray:
        """Rows of the candidates among the proposals."""
        return np.arange(1, len(self.ep) + 1)

    def candidate_subscores(self) -> dict[str, np.ndarray]:
        return {k: v[self.candidates] for k, v in self.subscores.items()}


def _checked_states(cache: MetricCache, cfg: ScorerConfig, reference_states, candidate_states, human_states,
                    previous_states) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(reference, candidates, human or None) as float64, after checking shapes and what the metric needs."""
    ref = np.asarray(reference_states, dtype=np.float64)
    cand = np.asarray(candidate_states, dtype=np.float64)
    if ref.shape != (cfg.num_states, STATE_DIM):
        raise ScoringError(f"reference states have shape {ref.shape}, expected ({cfg.num_states}, {STATE_DIM})")
    if cand.ndim != 3 or len(cand) == 0:
        raise ScoringError(
            f"candidate states have shape {cand.shape}, expected (N >= 1, {cfg.num_states}, {STATE_DIM})")
    if not cfg.is_v2 and previous_states is not None:
        raise ValueError("previous_states (extended comfort) only exist in epdms-v2")
    use_human = cfg.is_v2 and cfg.human_penalty_filter and cache.scene_type == "original"
    if use_human and human_states is None:
        raise ScoringError(f"scene {cache.token!r} is original but has no simulated human trajectory for the filter")
    human = np.asarray(human_states, dtype=np.float64) if use_human else None
    return ref, cand, human


def _evaluate_pairs(scene: PreparedScene, ref: np.ndarray, cand: np.ndarray, human: np.ndarray | None,
                    detailed: bool) -> _Pairs:
    """Evaluate [reference, candidates..., human] in one pass, then EP per [reference, candidate] pair."""
    cfg = scene.config
    props = [ref[None], cand] + ([human[None]] if human is not None else [])
    pm = evaluate_proposals(scene, np.concatenate(props, axis=0), detailed=detailed)
    mult = pm.multiplier(cfg)
    n = len(cand)
    idx = np.arange(1, n + 1)
    pair_p = np.stack([np.full(n, pm.progress_m[0]), pm.progress_m[idx]], axis=1)
    pair_m = np.stack([np.full(n, mult[0]), mult[idx]], axis=1)
    ep_pair, best, normalised = M.pair_ep(pair_p, pair_m, cfg.progress_distance_threshold, masked=cfg.ep_masked)
    return _Pairs(pm, mult, pm.subscores(cfg), ep_pair[:, 1], ep_pair[:, 0], best, normalised)


def _v1_result(pairs: _Pairs, cfg: ScorerConfig, common: dict) -> ScoreResult:
    """PDMS (v1.1) of each candidate and of the reference in its pair: NC * DAC * the weighted mean of EP, TTC, C
    (and DDC, weight 0) (ref 2.11)."""
    sub, ref_sub, ep, ref_ep = pairs.candidate_subscores(), _row(pairs.subscores, 0), pairs.ep, pairs.reference_ep
    score = M.v1_score(sub["NC"], sub["DAC"], ep, sub["TTC"], sub["C"], sub["DDC"], cfg)
    ref_score = M.v1_score(ref_sub["NC"], ref_sub["DAC"], ref_ep, ref_sub["TTC"], ref_sub["C"], ref_sub["DDC"], cfg)
    subscores = {"NC": sub["NC"], "DAC": sub["DAC"], "DDC": sub["DDC"], "TTC": sub["TTC"], "EP": ep, "C": sub["C"]}
    return ScoreResult(score=score, subscores=subscores, multiplicative_prod=pairs.multiplier[pairs.candidates],
                       reference_score=ref_score, **common)


def _extended_comfort(cand: np.ndarray, previous_states, previous_gap_s: float, cfg: ScorerConfig) -> np.ndarray:
    """v2 EC of each candidate against the previous frame's (N,) plans; NaN without a previous frame."""
    if previous_states is None:
        return np.full(len(cand), np.nan)
    prev = np.asarray(previous_states, dtype=np.float64)
    if prev.shape not in (cand.shape, cand.shape[1:]):
        raise ScoringError(f"previous_states have shape {prev.shape}, expected {cand.shape} or {cand.shape[1:]}")
    prev = np.broadcast_to(prev, cand.shape)
    if not np.all(np.isfinite(prev)):
        raise ScoringError("previous_states contain non-finite values")
    return M.extended_comfort(cand, prev, previous_gap_s, cfg.dt_s, cfg.extended_comfort)


def _human_subscores(pairs: _Pairs, cfg: ScorerConfig) -> dict[str, float]:
    """The v2 human's sub-scores (last proposal), EP in its own pair, HC = 1 (it is scored without a past: v2
    README, "HC"; ref 3.3)."""
    pm, h = pairs.proposals, len(pairs.proposals.nc) - 1
    h_ep = M.pair_ep(np.array([pm.progress_m[h]]), np.array([pairs.multiplier[h]]), cfg.progress_distance_threshold,
                     masked=cfg.ep_masked)[0][0]
    human_sub = _row(pairs.subscores, h)
    human_sub["EP"] = float(h_ep)
    human_sub["HC"] = 1.0
    return human_sub


def _v2_result(pairs: _Pairs, cfg: ScorerConfig, ec: np.ndarray, use_human: bool, scene: PreparedScene,
               keep_states: bool, common: dict) -> ScoreResult:
    """EPDMS (v2): the human filter (original scenes), then the aggregation with EC (ref 3.2-3.4)."""
    sub, ref_sub, ep, n = pairs.candidate_subscores(), _row(pairs.subscores, 0), pairs.ep, len(pairs.ep)
    before = {"NC": sub["NC"], "DAC": sub["DAC"], "DDC": sub["DDC"], "TLC": sub["TLC"], "EP": ep,
              "TTC": sub["TTC"], "LK": sub["LK"], "HC": sub["HC"]}
    human_sub = None
    overridden: tuple[tuple[str, ...], ...] = tuple(() for _ in range(n))
    after = before
    if use_human:
        human_sub = _human_subscores(pairs, cfg)
        after, overridden = M.human_filter(before, human_sub, V2_FILTERED)
    prod = M.v2_multiplier(after["NC"], after["DAC"], after["DDC"], after["TLC"])
    score, without_ec = M.v2_score(prod, after["EP"], after["TTC"], after["LK"], after["HC"], ec, cfg)
    _, ref_score = M.v2_score(pairs.multiplier[0], pairs.reference_ep, ref_sub["TTC"], ref_sub["LK"], ref_sub["HC"],
                              np.full(n, np.nan), cfg)
    subscores = dict(after)
    subscores["EC"] = ec
    pm = pairs.proposals
    return ScoreResult(
        score=score, subscores=subscores, multiplicative_prod=prod, reference_score=ref_score,
        lane_keeping_fail_step=pm.lane_keeping.first_fail_step[pairs.candidates], score_without_ec=without_ec,
        subscores_before_filter=before, overridden=overridden, human_subscores=human_sub,
        removed_tokens=scene.removed_tokens,
        human_states=pm.states[-1] if (keep_states and use_human) else None, **common,
    )


def score_simulated(cache: MetricCache, reference_states: np.ndarray, candidate_states: np.ndarray,
                    metric: str = "pdms-v1.1", human_states: np.ndarray | None = None,
                    previous_states: np.ndarray | None = None, previous_gap_s: float = 0.5,
                    keep_states: bool = False, keep_details: bool = False,
                    scene: PreparedScene | None = None) -> ScoreResult:
    """Score already simulated proposals: reference (41, 11), candidates (N, 41, 11), v2 human (41, 11).

    This is the scoring half of ``score_candidates``; it is public so that metrics can be checked on given
    simulated states. ``previous_states`` (N, 41, 11) or (41, 11): the previous frame's simulated candidates,
    ``previous_gap_s`` before this frame, for v2 EC.
    """
    if metric not in METRICS:
        raise ValueError(f"metric {metric!r} is not one of {METRICS}")
    cfg = config_for(metric)
    scene = scene if scene is not None else prepare_scene(cache, cfg)
    ref, cand, human = _checked_states(cache, cfg, reference_states, candidate_states, human_states, previous_states)
    pairs = _evaluate_pairs(scene, ref, cand, human, keep_details)
    idx, pm = pairs.candidates, pairs.proposals
    common = dict(
        metric=metric, progress_m=pm.progress_m[idx], ep_max_progress_m=pairs.best_progress_m,
        ep_normalised=pairs.normalised, at_fault_collision_step=pm.collision_step[idx],
        ttc_violation_step=pm.ttc_step[idx], reference_subscores=_row(pairs.subscores, 0),
        reference_progress_m=float(pm.progress_m[0]), reference_ep=pairs.reference_ep,
        candidate_states=cand if keep_states else None, reference_states=ref if keep_states else None,
        details=pm if keep_details else None,
    )
    if not cfg.is_v2:
        return _v1_result(pairs, cfg, common)
    ec = _extended_comfort(cand, previous_states, previous_gap_s, cfg)
    return _v2_result(pairs, cfg, ec, human is not None, scene, keep_states, common)


def score_candidates(cache: MetricCache, candidates_local: np.ndarray, metric: str = "pdms-v1.1",
                     previous_states: np.ndarray | None = None, *, previous_gap_s: float = 0.5,
                     keep_states: bool = False, keep_details: bool = False) -> ScoreResult:
    """PDMS / EPDMS of N candidates (N, 8, 3) (local rear-axle poses at 0.5 .. 4.0 s) in one scene.

    The PDM-Closed reference, the candidates and (v2, original scenes) the human are interpolated to 10 Hz
    and simulated in one call; each candidate is then scored as its own [reference, candidate] pair.
    """
    from scoring.simulation import simulate
    from scoring.trajectory import candidate_input_states, reference_input_states

    if metric not in METRICS:
        raise ValueError(f"metric {metric!r} is not one of {METRICS}")
    cfg = config_for(metric)
    cand = np.asarray(candidates_local, dtype=np.float64)
    if cand.ndim != 3 or cand.shape[1:] != (N_POSES, POSE_DIM) or len(cand) == 0:
        raise ScoringError(f"candidates have shape {cand.shape}, expected (N >= 1, {N_POSES}, {POSE_DIM})")
    if not np.all(np.isfinite(cand)):
        bad = sorted(set(np.flatnonzero(~np.all(np.isfinite(cand), axis=(1, 2))).tolist()))
        raise ScoringError(f"candidates {bad} contain non-finite poses")
    if cache.pdm_closed_trajectory is None:
        raise ScoringError(f"scene {cache.token!r} has no PDM-Closed reference trajectory (EP cannot be normalised)")
    use_human = cfg.is_v2 and cfg.human_penalty_filter and cache.scene_type == "original"
    local = [cand]
    if use_human:
        if cache.human_trajectory is None:
            raise ScoringError(f"scene {cache.token!r} is original but has no human trajectory for the v2 filter")
        local.append(cache.human_trajectory[None])
    scene = prepare_scene(cache, cfg)
    ref_in = reference_input_states(cache.t0_us, cache.pdm_closed_trajectory)  # knots as stored, knot 0 too
    cand_in = candidate_input_states(cache.ego_state, cache.t0_us, np.concatenate(local, axis=0))
    sim = simulate(cache.ego_state, np.concatenate([ref_in[None], cand_in], axis=0))
    N = len(cand)
    return score_simulated(cache, sim[0], sim[1:N + 1], metric, human_states=sim[N + 1] if use_human else None,
                           previous_states=previous_states, previous_gap_s=previous_gap_s, keep_states=keep_states,
                           keep_details=keep_details, scene=scene)
