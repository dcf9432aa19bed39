"""The ``quadstep`` command line.

Commands: ``build`` (the main job), ``generate`` (write or ``--check`` generated/),
``check-gains CONFIG``, ``tune``, ``sim`` (fig1, track, adversarial, sweep) and ``teleop``
(keygen, onboard, master, relay: the real Internet link, docs/teleop.md).  Exit codes
of ``check-gains``: 0 every derived condition holds, 1 a derived condition fails (named),
2 an unreadable or incomplete configuration.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from .argtypes import int_at_least, output_problem

__all__ = ["main"]

REPO_ROOT = Path(__file__).resolve().parent.parent


def _check_gains(args: argparse.Namespace) -> int:
    from .check import format_report, run_checks
    from .config import ConfigError, load

    try:
        config = load(args.config)
    except ConfigError as exc:
        print(f"quadstep check-gains: {exc}", file=sys.stderr)
        return 2
    report = run_checks(config)
    sys.stdout.write(format_report(report, config))
    return 1 if report.failures else 0


def _generate(args: argparse.Namespace) -> int:
    from .codegen import emit
    from .codegen.catalogue import DEFAULT_OBSTACLES, catalogue

    outdir = Path(args.out)
    if args.check:  # nothing to create: a directory to compare with
        problem = None if outdir.is_dir() else "no such directory (nothing to check)"
    else:
        problem = output_problem(args.out)
    if problem:
        print(f"quadstep generate: --out {args.out}: {problem}", file=sys.stderr)
        return 2
    columns = DEFAULT_OBSTACLES if args.obstacles is None else args.obstacles
    specs = catalogue(columns)
    if args.check:
        diff = emit.check(specs, outdir)
        if diff:
            sys.stdout.write(diff)
            # the command that regenerates this directory, with these options
            committed = outdir.resolve() == (REPO_ROOT / "generated").resolve()
            rerun = "quadstep generate" + (
                "" if committed else f" --out {shlex.quote(str(outdir))}"
            )
            if columns != DEFAULT_OBSTACLES:
                rerun += f" --obstacles {columns}"
            print(
                f"quadstep generate --check: {outdir} is out of date, or was generated with "
                f"other options; '{rerun}' regenerates it"
                + (" (then commit it)" if committed else ""),
                file=sys.stderr,
            )
            return 1
        print(f"{outdir} is up to date")
        return 0
    written = emit.generate(specs, outdir)
    print(f"wrote {len(written)} files to {outdir}")
    return 0


def _build(args: argparse.Namespace) -> int:
    from .build import run_build

    problem = output_problem(args.out)
    if problem:
        print(f"quadstep build: --out {args.out}: {problem}", file=sys.stderr)
        return 2
    return run_build(Path(args.config), Path(args.out))


def _tune(args: argparse.Namespace) -> int:
    from . import tune

    return tune.run(args)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="quadstep", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("check-gains", help="verify every derived gain condition of a config")
    p.add_argument("config", help="TOML configuration (see examples/hummingbird.toml)")
    p.set_defaults(func=_check_gains)

    p = sub.add_parser("generate", help="generate C99 into generated/")
    p.add_argument("--out", default=str(REPO_ROOT / "generated"), help="output directory")
    p.add_argument(
        "--obstacles",
        type=int_at_least(1),
        default=None,
        help="obstacle columns of qs_vp (>= 1; default: those of the committed generated/, "
        "codegen.catalogue.DEFAULT_OBSTACLES)",
    )
    p.add_argument("--check", action="store_true", help="fail if the output would change")
    p.set_defaults(func=_generate)

    p = sub.add_parser("build", help="main job: derive, check, generate, compile, verify")
    p.add_argument("--config", default=str(REPO_ROOT / "examples" / "hummingbird.toml"))
    p.add_argument("--out", default=str(REPO_ROOT / "generated"))
    p.set_defaults(func=_build)

    from .sim import cli as sim_cli

    sim_cli.add_arguments(sub)

    from .teleop import cli as teleop_cli

    teleop_cli.add_arguments(sub)

    p = sub.add_parser("tune", help="propose gains from time constants and check them")
    from . import tune

    tune.add_arguments(p)
    p.set_defaults(func=_tune)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quadstep`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Process exit code.
    """
    args = _parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
