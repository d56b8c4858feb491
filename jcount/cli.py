"""The ``jcount`` command line (architecture.md "The run")."""
from __future__ import annotations

import argparse
import sys

from jcount import JcountError, configure


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _cmd_scene(args: argparse.Namespace) -> None:
    if args.regenerate_postures:
        from jcount.scene import postures
        postures.main()
        return
    from jcount import io
    from jcount.scene import sheet
    io.writable_path(args.out, "--out")
    sheet.write_sheet(args.out, seed=args.seed)
    print(f"wrote {args.out}")


def _positive_int(text: str) -> int:
    value = _nonneg_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _study(text: str):
    if text.endswith(".toml"):
        return text
    if text not in ("1", "2", "3"):
        raise argparse.ArgumentTypeError(f"unknown study {text!r}; known: 1, 2, 3 or a "
                                         f"study .toml file")
    return int(text)


def _seeds(args: argparse.Namespace) -> list[int]:
    return list(range(args.first_seed, args.first_seed + args.seeds))


def _cmd_pretrain(args: argparse.Namespace) -> None:
    from jcount import io, studies
    from jcount.engine import cache
    from jcount.studies import run
    cfg = studies.pretraining_config(args.scale)
    out = args.out or f"results/pretrain-{args.scale}"
    io.writable_dir(out, "--out")
    seeds = _seeds(args)
    _, metrics = cache.pretrain(cfg, seeds, progress=not args.quiet)
    summary = run.write_pretraining(out, cfg, seeds, metrics)
    for stage in cfg.pretraining:
        acc = summary[stage.name]
        skills = [k for k in ("do_nothing", "pointing", "recitation") if k in stage.skills]
        print(stage.name + ": " + ", ".join(
            f"{k} number {acc['number'][k]:.3f} gesture {acc['gesture'][k]:.3f}"
            for k in skills))
    print(f"wrote {out}/config.toml, metrics.npz, summary.json; the pre-trained networks "
          f"are in {cache.cache_dir() / 'pretrained' / cfg.pretraining_key()}")


def _cmd_study(args: argparse.Namespace) -> None:
    import json

    from jcount import io, studies
    from jcount.studies import run
    cfg = studies.study_config(args.study, args.scale)
    out = args.out or studies.default_out(args.study, args.scale)
    io.writable_dir(out, "--out")
    changes = studies.scale_changes(args.study, args.scale)
    if changes:
        print(f"{args.scale} scale (the study's [quick] table; --scale paper runs it as "
              f"written): " + ", ".join(changes), file=sys.stderr)
    summary = run.run_study(cfg, _seeds(args), out, resume=args.resume,
                            progress=not args.quiet, cluster=_joined(args),
                            source=str(args.study))
    keep = {k: summary[k] for k in ("study", "seeds", "scale", "iterations", "length",
                                    "count_point", "count_nopoint", "puppet", "wall_s")}
    print(json.dumps(keep))
    print(f"wrote {out}/config.toml, metrics.npz, summary.json")
    if not args.no_report:
        from jcount import studies
        from jcount.findings import report
        report.write_report(out, studies.description)
        print(f"wrote {out}/report.md and {out}/figures/")


def _cmd_paper(args: argparse.Namespace) -> None:
    from jcount import io
    from jcount.studies import paper
    out = args.out or ("results/paper" + ("" if args.scale == "paper" else f"-{args.scale}"))
    io.writable_dir(out, "--out")
    path = paper.run_paper(_seeds(args), out, args.scale, progress=not args.quiet)
    timing = path.parent / "paper.json"
    print(f"wrote {path} (the findings table)" + (f" and {timing}" if timing.exists() else "")
          + f"; the studies in {path.parent}/")


def _cmd_report(args: argparse.Namespace) -> None:
    from jcount import io, studies
    from jcount.findings import report
    io.writable_dir(args.run_dir, "run folder")
    path = report.write_report(args.run_dir, studies.description)
    print(f"wrote {path} and {path.parent / 'figures'}/")


def _cmd_beyond(args: argparse.Namespace) -> None:
    from jcount import io
    from jcount.beyond import beyond_report
    io.writable_dir(args.out or beyond_report.default_out(args.run_dir), "--out")
    path = beyond_report.write_beyond(args.run_dir, args.out, progress=not args.quiet,
                                      beside_dir=args.beside)
    print(f"wrote {path.parent}/beyond.npz, beyond.json, report.md and figures/")


def _cmd_show(args: argparse.Namespace) -> None:
    from pathlib import Path

    from jcount import io
    from jcount.beyond import show
    out = args.out or (Path("results") / "show" / Path(args.run_dir).resolve().name /
                       f"{args.skill}-seed{args.seed if args.seed is not None else 'first'}"
                       f"-{'layout' if args.layout else f'n{args.numerosity or 5}'}")
    io.writable_dir(Path(out).parent, "--out's folder")
    paths = show.write(args.run_dir, out, seed=args.seed, skill=args.skill,
                       layout=args.layout, n=args.numerosity, point=args.point)
    print("wrote " + ", ".join(map(str, paths)))


def _cmd_robustness(args: argparse.Namespace) -> None:
    from jcount import io
    from jcount.beyond import robustness
    io.writable_dir(args.out, "--out")
    path = robustness.write_robustness(args.run_dirs, args.out)
    print(f"wrote {path} and {path.parent / 'robustness.json'}")


def _cmd_sweep(args: argparse.Namespace) -> None:
    from jcount import io, sweep
    io.writable_dir(args.out, "--out")
    summary = sweep.run_sweep(args.file, args.out, resume=args.resume,
                              progress=not args.quiet, one_by_one=args.one_by_one,
                              cluster=_joined(args))
    best = summary["best"]
    print(f"{summary['points']} points x {len(summary['seeds'])} seeds in "
          f"{summary['groups']} program(s), {summary['wall_s']} s; best: point "
          f"{best['point']} {summary['score']} {best['mean']:.3f}")
    print(f"wrote {args.out}/points.csv, points.json, best.toml, summary.json, figures/")


def _cmd_multiverse(args: argparse.Namespace) -> None:
    from jcount import io
    from jcount.multiverse import runner
    from jcount.multiverse.spec import load_multiverse
    mv = load_multiverse(args.file)               # every universe checked before a run
    io.writable_dir(args.out, "--out")
    result = runner.run_multiverse(mv, args.file, args.out, progress=not args.quiet)
    admissible = sum(u["admissible"] for u in result["universes"])
    print(f"{len(result['universes'])} universes, {admissible} admissible; wrote "
          f"{args.out}/multiverse.json, report.md, figures/")


def _cluster(args: argparse.Namespace):
    """``--ray [ADDRESS]``: a ``cluster.Cluster`` (checked for Ray before anything runs)."""
    if args.ray is None:
        return None
    from jcount import cluster
    cluster.require_ray()
    return cluster.Cluster(None if args.ray == LOCAL else args.ray, args.task_cpus)


def _joined(args: argparse.Namespace):
    """``_cluster``, joined (or started) now: before anything is written, and before JAX
    starts its threads (Ray's processes are then not forked from a process running
    JAX, which JAX warns may deadlock)."""
    c = _cluster(args)
    if c is not None:
        from jcount import cluster
        cluster.connect(c)
    return c


def ray_options(p) -> None:
    p.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                   help="run on Ray (pip install -e '.[ray]'): one task per group of runs; "
                        "no ADDRESS starts a local cluster, else join a running one "
                        "(e.g. auto, or HEAD:6379)")
    p.add_argument("--task-cpus", type=_positive_int, default=1,
                   help="with --ray: the CPUs (JAX devices) each task holds [%(default)s]")


LOCAL = "<local>"


def _cmd_bench(args: argparse.Namespace) -> None:
    from jcount import bench, io
    if args.out:
        io.writable_dir(args.out, "--out")
    bench.main(as_json=args.json, many=args.seeds, iterations=args.iterations,
               out=args.out or None, torch=not args.no_torch, plain=not args.no_plain,
               study=args.study)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jcount", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    scene = sub.add_parser("scene", help="write a PNG sheet of example camera frames")
    scene.add_argument("--out", default="results/scene.png", help="PNG path [%(default)s]")
    scene.add_argument("--seed", type=_nonneg_int, default=0, help="PRNG seed [%(default)s]")
    scene.add_argument("--regenerate-postures", action="store_true",
                       help="solve the 12 x 7 posture table by inverse kinematics again and "
                            "write it to the package data")
    scene.set_defaults(run=_cmd_scene)

    def run_options(p, seeds_default):
        p.add_argument("--seeds", type=_positive_int, default=seeds_default,
                       help="number of seeds, run as one program (seeds K..K+N-1, "
                            "K: --first-seed) "
                            "[%(default)s]")
        p.add_argument("--first-seed", type=_nonneg_int, default=0,
                       help="the first seed: seeds K..K+N-1 (a second set of seeds: "
                            "--first-seed 30) [%(default)s]")
        p.add_argument("--scale", choices=("quick", "paper"), default="quick",
                       help="quick: a shortened protocol; paper: the paper's [%(default)s]")
        p.add_argument("--quiet", action="store_true", help="no progress bar")

    pre = sub.add_parser("pretrain", help="pre-train seeds (gesture, then recitation) into "
                                          "the cache that every study reuses")
    run_options(pre, 4)
    pre.add_argument("--out", default=None,
                     help="folder for its metrics and summary [results/pretrain-<scale>]")
    pre.set_defaults(run=_cmd_pretrain)

    study = sub.add_parser("study", help="run a study: pre-training (cached) and its main "
                                         "training; writes config.toml, metrics.npz, "
                                         "summary.json")
    study.add_argument("study", type=_study, help="1, 2, 3 or a study .toml file (see "
                                                  "jcount/studies/)")
    run_options(study, 4)
    study.add_argument("--out", default=None,
                       help="output folder [results/study<N> at paper scale, "
                            "results/study<N>-quick at quick]")
    study.add_argument("--resume", action="store_true",
                       help="continue the run in --out from its last checkpoint")
    study.add_argument("--no-report", action="store_true",
                       help="skip report.md and figures/ (make them later: jcount report)")
    ray_options(study)
    study.set_defaults(run=_cmd_study)

    pap = sub.add_parser("paper", help="the whole protocol: the pre-training and Studies "
                                       "1-3 in one resumable command, with an index "
                                       "report and the findings table")
    run_options(pap, 30)
    pap.set_defaults(scale="paper")
    pap.add_argument("--out", default=None,
                     help="output folder, the studies' folders in it [results/paper at "
                          "paper scale, results/paper-quick at quick]")
    pap.set_defaults(run=_cmd_paper)

    rep = sub.add_parser("report", help="statistics, figures and report.md of a study run")
    rep.add_argument("run_dir", help="a folder a study wrote (config.toml, metrics.npz)")
    rep.set_defaults(run=_cmd_report)

    bey = sub.add_parser("beyond", help="analyses beyond the paper of a study's final "
                                        "networks: the puppet-incorrect condition, the "
                                        "anatomy of errors, Hidden 4 over a count")
    bey.add_argument("run_dir", help="a folder a study wrote (its final networks are in "
                                     "the cache)")
    bey.add_argument("--out", default=None,
                     help="output folder [results/beyond/<run folder's name>]")
    bey.add_argument("--beside", default=None, metavar="BASE_DIR",
                     help="also compare the run, seed by seed, with a run of the same "
                          "study, seeds and pre-training trained otherwise (its analysis "
                          "written first, at results/beyond/<its name>)")
    bey.add_argument("--quiet", action="store_true", help="no progress bar")
    bey.set_defaults(run=_cmd_beyond)

    sh = sub.add_parser("show", help="watch a run's network count: the 15 camera frames "
                                     "with its hand, words and pointing (PNG sheet, GIF)")
    sh.add_argument("run_dir", help="a folder a study wrote (its final networks are in "
                                    "the cache)")
    sh.add_argument("--seed", type=_nonneg_int, default=None,
                    help="which of the run's seeds [its first]")
    sh.add_argument("--skill", default="count_point",
                    help="a skill's name or number (1..6) [%(default)s]")
    sh.add_argument("--layout", default=None,
                    help='the balls, "COL[:ROW],..." (columns 0..10, rows 0..4, row 2 if '
                         'left out); else a test layout of --numerosity balls')
    sh.add_argument("--numerosity", type=_positive_int, default=None,
                    help="the first layout of this many balls in the seed's standard test "
                         "set [5]")
    sh.add_argument("--point", type=_nonneg_int, default=None,
                    help="the evaluation point (iteration) whose network to show; only "
                         "the final one is kept [final]")
    sh.add_argument("--out", default=None,
                    help="FILE.png (contact sheet), FILE.gif (animation), or FILE for both "
                         "[results/show/<run>/<skill>-seed<N>-n<k>]")
    sh.set_defaults(run=_cmd_show)

    rob = sub.add_parser("robustness", help="which findings of a study hold in every run "
                                            "of it (other seeds, another rendering)")
    rob.add_argument("run_dirs", nargs="+", help="two or more folders of one study's runs")
    rob.add_argument("--out", required=True, help="output folder (e.g. "
                                                  "results/robustness/study2)")
    rob.set_defaults(run=_cmd_robustness)

    sw = sub.add_parser("sweep", help="a hyperparameter grid (sweeps/*.toml): every point "
                                      "and seed, points sharing shapes as one program")
    sw.add_argument("file", help="a sweep .toml file (see sweeps/)")
    sw.add_argument("--out", required=True, help="output folder (e.g. results/sweeps/NAME)")
    sw.add_argument("--resume", action="store_true",
                    help="continue the sweep in --out: finished groups are kept, the "
                         "running one resumes from its checkpoint")
    sw.add_argument("--one-by-one", action="store_true",
                    help="run every point as its own program (to compare against)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    ray_options(sw)
    sw.set_defaults(run=_cmd_sweep)

    mv = sub.add_parser("multiverse", help="which findings survive the paper's unstated "
                                           "choices: universes of calibration knobs, each "
                                           "gated on the preconditions (sweeps/multiverse.toml)")
    mv.add_argument("file", help="a multiverse .toml file (see sweeps/multiverse.toml)")
    mv.add_argument("--out", required=True, help="output folder (e.g. results/multiverse); "
                                                 "run again, it continues where it stopped")
    mv.add_argument("--quiet", action="store_true", help="no progress bar")
    mv.set_defaults(run=_cmd_multiverse)

    bench = sub.add_parser("bench", help="measure training and evaluation throughput")
    bench.add_argument("--json", action="store_true", help="print JSON, not a table")
    bench.add_argument("--seeds", type=_positive_int, default=30,
                       help="seeds of the many-seed program [%(default)s]")
    bench.add_argument("--iterations", type=_positive_int, default=4,
                       help="iterations per timed chunk [%(default)s]")
    bench.add_argument("--out", default="results/bench",
                       help="folder for bench.json and bench.md ('' for none) [%(default)s]")
    bench.add_argument("--no-torch", action="store_true",
                       help="skip the PyTorch loop (it runs when torch is installed)")
    bench.add_argument("--no-plain", action="store_true",
                       help="skip the plain (reference) path's rows")
    bench.add_argument("--study", type=_study, default=2,
                       help="the study (1, 2, 3 or a study file) whose config and main "
                            "training are timed [%(default)s]")
    bench.set_defaults(run=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    configure()
    try:
        args.run(args)
    except JcountError as e:
        print(f"jcount: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
