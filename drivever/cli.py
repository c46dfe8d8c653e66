"""`drivever` command line: one subcommand per stage; each handler imports its stage lazily."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivever.argtypes import positive_int
from drivever.parallel import TasksFailed, add_parallel_arguments, parallel_from_args
from scenes.scene_filters import DEFAULT_SPEC, RULE_NAMES, SPEC_HELP
from scoring.scene_filter import ChallengingRule


def _image_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size {text!r} is not WxH, e.g. 640x360") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"image size {text!r} is too small (at least 16x16)")
    return w, h


def cmd_world(args: argparse.Namespace) -> int:
    from scenes.world.generate import generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    summary = generate_split(
        args.out,
        args.split,
        num_logs=args.logs,
        seed=args.seed,
        image_size=args.image_size,
        progress=not args.quiet,
        finalize_cache=add_pdm_closed_reference,
        parallel=parallel_from_args(args),
    )
    import json

    out = Path(args.out) / f"world_summary_{args.split}.json"
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=1, sort_keys=True, default=str))
    tmp.replace(out)
    for k, v in summary.items():
        if k != "logs":
            print(f"{k}: {v}")
    print(f"wrote {out} (per-log details)")
    if not args.no_scene_filter:
        out, _ = write_filter(Path(args.out), args.split, ChallengingRule(), parallel_from_args(args), not args.quiet)
        print(f"wrote {out}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from scenes.visualize import show_scene

    out = show_scene(args.data, args.split, args.token, args.out)
    print(f"wrote {out}")
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from scoring.split_scoring import score_split_command

    return score_split_command(args.data, args.split, args.trajectories, args.metric, args.out,
                               parallel=parallel_from_args(args), progress=not args.quiet,
                               frame_interval=args.frame_interval, scene_filter=args.scene_filter)


def cmd_scene_filter(args: argparse.Namespace) -> int:
    from scoring.scene_filter import make_rule

    rule = make_rule(args.rule, cv_max=args.cv_max, human_min=args.human_min)
    out, kept = write_filter(args.data, args.split, rule, parallel_from_args(args), not args.quiet, args.out)
    print(f"wrote {out}")
    return 0 if kept else 1


def write_filter(data_root: Path, split: str, rule: ChallengingRule, parallel, progress: bool,
                 out: Path | None = None) -> tuple[Path, int]:
    """Compute, write (default DATA/scene_filters/SPLIT/RULE.json) and print a split's scene filter; (path, kept)."""
    from scenes.scene_filters import filter_path, write_scene_filter
    from scoring.scene_filter import compute_scene_filter, format_keep_table

    document = compute_scene_filter(data_root, split, rule, parallel=parallel, progress=progress)
    out = write_scene_filter(out or filter_path(data_root, split, rule.name), document)
    print(format_keep_table(document))
    return out, len(document["tokens"])


def cmd_parity(args: argparse.Namespace) -> int:
    from scoring.parity import ParityReport, run_cache_parity, run_parity

    if not args.golden and not args.cache:
        raise ValueError("give --golden DIR..., or --cache DIR --plans FILE --official CSV...")
    if args.cache and not (args.plans and args.official):
        raise ValueError("--cache needs --plans (the candidates) and --official (the official score CSVs)")
    report = run_parity(*args.golden) if args.golden else ParityReport()
    if args.cache:
        report = run_cache_parity(args.cache, args.plans, args.official, report)
    print(report.to_text())
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(report.to_markdown(command=" ".join(["drivever", "parity"] + sys.argv[2:])))
        tmp.replace(out)
        print(f"wrote {out}")
    return 0 if report.ok else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drivever",
        description="DriveVer: a test-time verifier for end-to-end driving planners. "
        "Stages: build a synthetic NAVSIM-format world, look at it, score trajectories with NAVSIM's PDM score, "
        "and check the scorer against official NAVSIM results.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    w = sub.add_parser("world", help="write a synthetic split in the NAVSIM format (logs, camera JPEGs, metric cache)")
    w.add_argument("--out", required=True, type=Path, help="data root; gets navsim_logs/, sensor_blobs/, metric_cache/, maps/")
    w.add_argument("--split", required=True, help="split name, e.g. navtrain or navtest")
    w.add_argument("--logs", required=True, type=positive_int, help="number of logs (episodes) to simulate")
    w.add_argument("--seed", type=int, default=0, help="random seed; the same seed writes the same bytes (default 0)")
    w.add_argument("--image-size", type=_image_size, default=(640, 360), help="camera image WxH (default 640x360)")
    add_parallel_arguments(w)
    w.add_argument("--no-scene-filter", action="store_true",
                   help="do not write the split's challenging scene filter (scene_filters/SPLIT/challenging.json)")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_world)

    s = sub.add_parser("show", help="draw the four cameras and a bird's-eye view of one scene into a PNG")
    s.add_argument("--data", required=True, type=Path, help="data root written by `drivever world`")
    s.add_argument("--split", required=True, help="split name")
    s.add_argument("--token", default=None, help="scene token (default: the split's first scene)")
    s.add_argument("--out", required=True, type=Path, help="output PNG file")
    s.set_defaults(func=cmd_show)

    sc = sub.add_parser("score", help="score trajectories of every scene of a split with PDMS (v1.1) or EPDMS (v2)")
    sc.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/ and metric_cache/")
    sc.add_argument("--split", required=True, help="split name")
    sc.add_argument(
        "--trajectories",
        required=True,
        help="an .npz with `tokens` (S,) and `trajectories` (S, N, 8, 3), or a built-in agent: "
        "human, constant-velocity, pdm-closed",
    )
    sc.add_argument("--metric", choices=("pdms", "epdms"), default="pdms", help="pdms = NAVSIM v1.1, epdms = NAVSIM v2")
    sc.add_argument("--out", required=True, type=Path, help="CSV with one row per (token, candidate)")
    sc.add_argument("--frame-interval", type=positive_int, default=1,
                    help="a scene every K frames, as NAVSIM's scene filter (navtrain/navtest: 1, the default)")
    sc.add_argument("--scene-filter", default=DEFAULT_SPEC, help=SPEC_HELP)
    add_parallel_arguments(sc)
    sc.add_argument("--quiet", action="store_true", help="no progress bar")
    sc.set_defaults(func=cmd_score)

    sf = sub.add_parser("scene-filter", help="keep a split's challenging scenes (NAVSIM-style filtered split): "
                        "writes DATA/scene_filters/SPLIT/RULE.json")
    sf.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/ and metric_cache/")
    sf.add_argument("--split", required=True, help="split name")
    sf.add_argument("--rule", default="challenging", choices=RULE_NAMES,
                    help="challenging: drop scenes constant velocity solves and scenes whose human fails")
    sf.add_argument("--cv-max", type=float, default=ChallengingRule.cv_max,
                    help=f"drop scenes where constant velocity reaches this PDMS (default {ChallengingRule.cv_max})")
    sf.add_argument("--human-min", type=float, default=ChallengingRule.human_min,
                    help=f"drop scenes where the human scores below this PDMS (default {ChallengingRule.human_min})")
    sf.add_argument("--out", type=Path, default=None, help="filter file (default DATA/scene_filters/SPLIT/RULE.json)")
    add_parallel_arguments(sf)
    sf.add_argument("--quiet", action="store_true", help="no progress bar")
    sf.set_defaults(func=cmd_scene_filter)

    from dataset.dataset_commands import add_dataset_arguments, add_stats_arguments, main_dataset, main_dataset_stats

    d = sub.add_parser("dataset", help="build the condition-driven verification dataset (candidates, scores, labels)")
    add_dataset_arguments(d)
    d.set_defaults(func=main_dataset)
    ds = sub.add_parser("dataset-stats", help="class balance, score histograms, per-command counts, fill rate")
    add_stats_arguments(ds)
    ds.set_defaults(func=main_dataset_stats)

    from evaluation.verify_command import add_verify_arguments, main_verify

    v = sub.add_parser("verify", help="run the ONNX verifier over a split's plans (gate, then refine)")
    add_verify_arguments(v)
    v.set_defaults(func=main_verify)

    # Stage commands defined beside their stages: (add_arguments, main, help) per name.
    from browser import commands as browser_commands
    from calibration import commands as calibration_commands
    from evaluation import commands as evaluation_commands
    from models import commands as model_commands

    stage_commands = dict(model_commands.COMMANDS)
    stage_commands.update(evaluation_commands.COMMANDS)
    stage_commands.update(browser_commands.COMMANDS)
    for name, (add_arguments, handler, help_text) in stage_commands.items():
        sp = sub.add_parser(name, help=help_text)
        add_arguments(sp)
        sp.set_defaults(func=handler)
    for cmd in calibration_commands.COMMANDS:
        sp = sub.add_parser(cmd.name, help=cmd.help)
        cmd.add_arguments(sp)
        sp.set_defaults(func=cmd)

    from navsim_import.importer import add_import_arguments, main_import

    im = sub.add_parser("import-navsim-cache", help="convert official NAVSIM v1.1 metric caches into DriveVer's "
                        "metric cache (no navsim / nuPlan needed)")
    add_import_arguments(im)
    im.set_defaults(func=main_import)

    pa = sub.add_parser("parity", help="score golden scenes from the official NAVSIM code and compare, case by case")
    pa.add_argument("--golden", nargs="+", type=Path, default=[], help="golden folder(s), e.g. ../shared/golden/pdms-v1.1")
    pa.add_argument("--cache", type=Path, default=None,
                    help="a NAVSIM v1.1 metric cache folder to score (read in place, nothing written)")
    pa.add_argument("--plans", type=Path, default=None,
                    help="with --cache: candidates .npz (`tokens`, `trajectories` (S, N, 8, 3), optional `names`)")
    pa.add_argument("--official", nargs="+", default=[],
                    help="with --cache: official run_pdm_score CSVs, one per candidate: scores_<NAME>.csv or NAME=FILE")
    pa.add_argument("--out", type=Path, default=None, help="write the Markdown parity report here")
    pa.set_defaults(func=cmd_parity)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"drivever {args.command}: error: {e}", file=sys.stderr)
        return 2
    except TasksFailed as e:  # the other logs are written; a rerun resumes with the failed ones
        print(f"drivever {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
