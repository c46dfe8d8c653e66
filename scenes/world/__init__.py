"""The synthetic driving world: seeded maps, traffic, a human-like ego, NAVSIM-format logs and metric caches.

Entry point: `generate_split(out_dir, split, num_logs, seed, ...)` in `scenes.world.generate`
(also `python -m scenes.world.generate --help`). Modules, one job each:

- `geometry`     polylines with arc length, offsets, projection, Hermite curves
- `road_map`     `RoadMap`: lanes, lane connectors, roadblocks (+ connectors), intersections, car parks,
                 painted lines, signal heads and plans; JSON save/load; shapely queries
- `layouts`      seeded layouts: straight, curve, 4-way (`cross`), T (`tee`), road with car park
- `route`        route -> starting lane -> Dijkstra centerline (PDM-Closed steps 4-5)
- `command`      the driving command (left / straight / right / unknown)
- `lane_path`    driveable paths through consecutive lanes
- `traffic`      10 Hz actors: IDM vehicles and cyclists, pedestrians, static objects, split-phase signals
- `expert`       the ego's human driver (IDM, red lights, lane changes, per-log style)
- `actors`       factories for road users and objects; deterministic tokens
- `scenarios`    episode set-ups per scenario label (curve, turn, red light, stopped car, ...)
- `episode`      runs one episode and records what the log needs
- `render_world` map + boxes + lights -> the renderer's `RenderWorld`
- `log_writer`   per-frame NAVSIM dicts and camera JPEGs
- `observation`  2 Hz boxes -> 10 Hz observation of the metric cache
- `metric_cache_builder`  a scene's `MetricCache` from the written log and map
- `generate`     `WorldConfig`, `generate_log`, `generate_split`, CLI
"""
from scenes.world.generate import WorldConfig, generate_log, generate_split
from scenes.world.road_map import RoadMap

__all__ = ["RoadMap", "WorldConfig", "generate_log", "generate_split"]
