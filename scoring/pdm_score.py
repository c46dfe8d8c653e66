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
    ref = np.asarray(reference_states, dtype=np.float64)
    cand = np.asarray(candidate_states, dtype=np.float64)
    if ref.shape != (cfg.num_states, STATE_DIM):
        raise ScoringError(f"reference states have shape {ref.shape}, expected ({cfg.num_states}, {STATE_DIM})")
    if cand.ndim != 3 or len(cand) == 0:
        raise ScoringError(
            f"candidate states have shape {cand.shape}, expected (N >= 1, {cfg.num_states}, {STATE_DIM})")
    N = len(cand)
    if not cfg.is_v2 and previous_states is not None:
        raise ValueError("previous_states (extended comfort) only exist in epdms-v2")
    use_human = cfg.is_v2 and cfg.human_penalty_filter and cache.scene_type == "original"
    if use_human and human_states is None:
        raise ScoringError(f"scene {cache.token!r} is original but has no simulated human trajectory for the filter")
    props = [ref[None], cand]
    if use_human:
        props.append(np.asarray(human_states, dtype=np.float64)[None])
    pm_all = evaluate_proposals(scene, np.concatenate(props, axis=0), detailed=keep_details)
    mult = pm_all.multiplier(cfg)
    sub_all = pm_all.subscores(cfg)
    idx = np.arange(1, N + 1)

    # EP per [reference, candidate] pair (ref 2.9 / 3.1).
    pair_p = np.stack([np.full(N, pm_all.progress_m[0]), pm_all.progress_m[idx]], axis=1)
    pair_m = np.stack([np.full(N, mult[0]), mult[idx]], axis=1)
    ep_pair, best, normalised = M.pair_ep(pair_p, pair_m, cfg.progress_distance_threshold, masked=cfg.ep_masked)
    ep, ref_ep = ep_pair[:, 1], ep_pair[:, 0]
    sub = {k: v[idx] for k, v in sub_all.items()}
    ref_sub = _row(sub_all, 0)

    common = dict(
        metric=metric, progress_m=pm_all.progress_m[idx], ep_max_progress_m=best, ep_normalised=normalised,
        at_fault_collision_step=pm_all.collision_step[idx], ttc_violation_step=pm_all.ttc_step[idx],
        reference_subscores=ref_sub, reference_progress_m=float(pm_all.progress_m[0]), reference_ep=ref_ep,
        candidate_states=cand if keep_states else None, reference_states=ref if keep_states else None,
        details=pm_all if keep_details else None,
    )
    if not cfg.is_v2:
        score = M.v1_score(sub["NC"], sub["DAC"], ep, sub["TTC"], sub["C"], sub["DDC"], cfg)
        ref_score = M.v1_score(ref_sub["NC"], ref_sub["DAC"], ref_ep, ref_sub["TTC"], ref_sub["C"], ref_sub["DDC"], cfg)
        subscores = {"NC": sub["NC"], "DAC": sub["DAC"], "DDC": sub["DDC"], "TTC": sub["TTC"], "EP": ep, "C": sub["C"]}
        return ScoreResult(score=score, subscores=subscores, multiplicative_prod=mult[idx], reference_score=ref_score,
                           **common)

    # v2: EC, then the human filter, then the aggregation (ref 3.2-3.4).
    ec = np.full(N, np.nan)
    if previous_states is not None:
        prev = np.asarray(previous_states, dtype=np.float64)
        if prev.shape not in (cand.shape, cand.shape[1:]):
            raise ScoringError(f"previous_states have shape {prev.shape}, expected {cand.shape} or {cand.shape[1:]}")
        prev = np.broadcast_to(prev, cand.shape)
        if not np.all(np.isfinite(prev)):
            raise ScoringError("previous_states contain non-finite values")
        ec = M.extended_comfort(cand, prev, previous_gap_s, cfg.dt_s, cfg.extended_comfort)
    before = {"NC": sub["NC"], "DAC": sub["DAC"], "DDC": sub["DDC"], "TLC": sub["TLC"], "EP": ep,
              "TTC": sub["TTC"], "LK": sub["LK"], "HC": sub["HC"]}
    human_sub = None
    overridden: tuple[tuple[str, ...], ...] = tuple(() for _ in range(N))
    after = before
    if use_human:
        h = len(pm_all.nc) - 1
        hm = mult[h]
        h_ep = M.pair_ep(np.array([pm_all.progress_m[h]]), np.array([hm]), cfg.progress_distance_threshold,
                         masked=cfg.ep_masked)[0][0]
        human_sub = _row(sub_all, h)
        human_sub["EP"] = float(h_ep)
        human_sub["HC"] = 1.0  # the human is scored without a past, so HC = 1 (v2 README, "HC"; ref 3.3)
        after, overridden = M.human_filter(before, human_sub, V2_FILTERED)
    prod = M.v2_multiplier(after["NC"], after["DAC"], after["DDC"], after["TLC"])
    score, without_ec = M.v2_score(prod, after["EP"], after["TTC"], after["LK"], after["HC"], ec, cfg)
    ref_prod = mult[0]
    _, ref_score = M.v2_score(ref_prod, ref_ep, ref_sub["TTC"], ref_sub["LK"], ref_sub["HC"], np.full(N, np.nan), cfg)
    subscores = dict(after)
    subscores["EC"] = ec
    return ScoreResult(
        score=score, subscores=subscores, multiplicative_prod=prod, reference_score=ref_score,
        lane_keeping_fail_step=pm_all.lane_keeping.first_fail_step[idx], score_without_ec=without_ec,
        subscores_before_filter=before, overridden=overridden, human_subscores=human_sub,
        removed_tokens=scene.removed_tokens,
        human_states=pm_all.states[-1] if (keep_states and use_human) else None, **common,
    )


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
    if cand.ndim != 3 or cand.shape[1:] != (8, 3) or len(cand) == 0:
        raise ScoringError(f"candidates have shape {cand.shape}, expected (N >= 1, 8, 3)")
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
