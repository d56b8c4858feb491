"""The ``jcount`` command line (SPEC section 10)."""
from __future__ import annotations

import argparse
import sys

from jcount import JcountError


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
    from jcount.scene import sheet
    sheet.write_sheet(args.out, seed=args.seed)
    print(f"wrote {args.out}")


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
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except JcountError as e:
        print(f"jcount: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
