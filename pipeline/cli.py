"""``python -m pipeline``: run, inspect and compare the staged pipeline.

Exit codes: 0 success, 1 ``diff`` found differences (or ``dvc-yaml --check`` found it
stale), 2 bad input (config, missing or damaged artefact, unknown stage), 3 a simulation
stopped because it went unstable, 4 a stage could not finish with the config given (no
equilibrium within its step budget, discs that cannot be placed: the message names the
setting), 130 interrupted by Ctrl-C (SIGINT), 143 by SIGTERM, 141 the output's reader closed it (``| head``).
"""
from __future__ import annotations

import argparse
import errno
import json
import signal
import sys
from pathlib import Path

DEFAULT_CONFIG = "configs/paper.yaml"
#: errors of writing a file even where the error names none
_WRITE_ERRNOS = {errno.ENOSPC, errno.EACCES, errno.EROFS, errno.EPERM, errno.EDQUOT, errno.ENOTDIR, errno.EISDIR}


def _stdout_closed() -> bool:
    """Whether stdout is a pipe whose reader has gone (poll reports an error on it); True where it cannot tell."""
    import select
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poll.poll(0))
    except (OSError, ValueError, AttributeError):  # no file descriptor (a test's capture), no poll
        return True


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that Python's own flush at exit does not raise into a closed pipe again."""
    import os
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):  # no file descriptor behind stdout (a test's capture)
        pass


def _tolerance(text: str) -> float:
    """A diff tolerance: a finite number >= 0 (argparse reports the error and exits with 2)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 0")
    return value


class OnceOption(argparse.Action):
    """An option that may be given once: a second value would silently replace the first (argparse keeps the last)."""

    def __call__(self, parser, namespace, values, option_string=None):
        if getattr(namespace, f"_{self.dest}_given", False):
            hint = ""
            if self.dest == "config":  # what two configs were likely meant for
                hint = (" (a config can extend another with `extends:`, and --set overrides a field)"
                        if "--set" in parser._option_string_actions else " (a config can extend another with `extends:`)")
            parser.error(f"{option_string} is given twice ({getattr(namespace, self.dest)} and {values}): give one"
                         f"{hint}")
        setattr(namespace, f"_{self.dest}_given", True)
        setattr(namespace, self.dest, values)


def _stage_names() -> list[str]:
    from stages import STAGE_NAMES
    return STAGE_NAMES


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def with_config(sp):
        sp.add_argument("--config", default=DEFAULT_CONFIG, action=OnceOption,
                        help=f"YAML config (default {DEFAULT_CONFIG})")
        sp.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="override one config field (repeatable, each field once)")
        sp.add_argument("--results", default="results", action=OnceOption, help="results root folder (default results/)")
        return sp

    def _command(name, help):
        """A subcommand whose --help starts with the line the command list shows."""
        return sub.add_parser(name, help=help, description=help)

    with_config(_command("all", help="run every stale stage in order"))
    sp = with_config(_command("run", help="run one stage and what it needs"))
    sp.add_argument("stage", choices=_stage_names(), help="the stage to make fresh")
    sp.add_argument("--force", action="store_true", help="re-run the stage even if fresh")
    sp = with_config(_command(
        "study", help="run a study (cached like a stage): accuracy, consolidation, stability or band_clipping"))
    sp.add_argument("name", choices=["accuracy", "consolidation", "stability", "band_clipping"])
    sp.add_argument("--force", action="store_true", help="re-run even if fresh")
    from pipeline import bench, sweep
    sweep.add_arguments(_command("sweep", help="run a parameter sweep (Dask distributed)"))
    bench.add_arguments(_command("bench", help="time steps of the biaxial test (optionally against LAMMPS)"))
    with_config(_command("status", help="fresh / stale (why) / missing per stage"))
    sp = with_config(_command("path", help="print a stage's artefact path"))
    sp.add_argument("stage", choices=_stage_names(), help="the stage whose artefact path to print")
    sp = with_config(_command("metrics", help="print every stage's metrics"))
    sp.add_argument("--json", action="store_true", help="print one JSON object, stage -> metrics")
    sp = _command("diff", help="compare two artefacts; exit 1 if they differ beyond tolerance")
    sp.add_argument("a", help="an artefact (.nc)")
    sp.add_argument("b", help="the artefact to compare it with (.nc)")
    sp.add_argument("--rtol", type=_tolerance, default=0.0, help="relative tolerance (>= 0)")
    sp.add_argument("--atol", type=_tolerance, default=0.0, help="absolute tolerance (>= 0, in the variable's units)")
    sp.add_argument("--ignore-provenance", action="store_true",
                    help="leave out the attributes that change with the code but not the data (code_version, "
                         "upstream_sha256), as the golden comparison does")
    sp = _command("bless", help="regenerate the golden smoke artefacts under tests/golden/ (deliberately)")
    sp.add_argument("--config", default="configs/smoke.yaml", action=OnceOption,
                    help="the config whose references to renew (smoke)")
    sp = _command("dvc-yaml", help="write dvc.yaml from the stage declarations")
    sp.add_argument("--check", action="store_true", help="exit 1 if the committed dvc.yaml is stale")
    sp.add_argument("--output", default="dvc.yaml", help="where to write it (dvc.yaml)")
    return p


def _graph(args, with_studies: bool = False):
    from pipeline.config import load_config
    from pipeline.graph import Graph
    from stages import STAGES, STUDIES
    cfg = load_config(args.config, args.overrides)
    return Graph(STAGES + (STUDIES if with_studies else []), cfg, args.results)


def _cmd_run(args, targets: list[str], with_studies: bool = False) -> int:
    from pipeline.lock import folder_lock
    graph = _graph(args, with_studies)
    with folder_lock(graph.folder):
        for t in targets:
            graph.run(t, force=getattr(args, "force", False))
    return 0


def _cmd_status(args) -> int:
    graph = _graph(args)
    states: dict[str, str] = {}
    for name in graph.order:
        state, reasons = graph.status(name)
        stale_inputs = [i for i in graph.stages[name].inputs if states.get(i) != "fresh"]
        if state == "fresh" and stale_inputs:
            state, reasons = "stale", [f"input {i} is {states[i]}" for i in stale_inputs]
        states[name] = state
        print(f"{name:14s} {state}" + (f": {'; '.join(reasons)}" if reasons else ""))
    return 0


def _cmd_metrics(args) -> int:
    graph = _graph(args)
    m = graph.metrics()
    if not m:
        print(f"no metrics in {graph.folder} yet: run `python -m pipeline all` (with the same --config/--results)",
              file=sys.stderr)
        return 2
    stale = {}
    for stage in m:  # metrics from an earlier config or code: shown, but said so (graph order: inputs first)
        state, reasons = graph.status(stage)
        reasons += [f"input {i} is stale" for i in graph.stages[stage].inputs if i in stale]
        if state != "fresh" or reasons:
            stale[stage] = "; ".join(reasons[:2]) + (" ..." if len(reasons) > 2 else "")
    if stale:
        print(f"note: the metrics of {', '.join(stale)} are from a run before the current config or code "
              "(`python -m pipeline all` renews them)", file=sys.stderr)
    if args.json:
        print(json.dumps(m, indent=2, sort_keys=True))
        return 0
    for stage, values in m.items():
        print(f"[{stage}]" + (f"  (stale: {stale[stage]})" if stage in stale else ""))
        for k, v in values.items():
            print(f"  {k:40s} {v:.6g}" if isinstance(v, float) else f"  {k:40s} {v}")
    return 0


def _cmd_diff(args) -> int:
    from pipeline.diff import diff_files
    from pipeline.diff import PROVENANCE
    diffs = diff_files(args.a, args.b, args.rtol, args.atol, ignore_attrs=PROVENANCE if args.ignore_provenance else ())
    for line in diffs:
        print(line)
    print(f"{len(diffs)} difference(s) beyond rtol={args.rtol} atol={args.atol}" if diffs else "identical within tolerance")
    return 1 if diffs else 0


def _cmd_dvc_yaml(args) -> int:
    from pipeline.dvcgen import dvc_yaml
    from stages import STAGES
    text = dvc_yaml(STAGES)
    out = Path(args.output)
    if args.check:
        if not out.is_file() or out.read_text() != text:
            print(f"{out} is stale: run `python -m pipeline dvc-yaml`", file=sys.stderr)
            return 1
        print(f"{out} is up to date")
        return 0
    out.write_text(text)
    print(f"wrote {out}")
    return 0


def _dispatch(args) -> int:
    """Run the command ``args`` names; its exit code."""
    if args.command == "all":
        return _cmd_run(args, [_stage_names()[-1]])
    if args.command == "run":
        return _cmd_run(args, [args.stage])
    if args.command == "study":
        return _cmd_run(args, [f"study_{args.name}"], with_studies=True)
    if args.command == "bench":
        from pipeline import bench
        return bench.main(args)
    if args.command == "sweep":
        from pipeline import sweep
        return sweep.main(args)
    if args.command == "status":
        return _cmd_status(args)
    if args.command == "path":
        print(_graph(args).artefact_path(args.stage))
        return 0
    if args.command == "metrics":
        return _cmd_metrics(args)
    if args.command == "diff":
        return _cmd_diff(args)
    if args.command == "bless":
        from pipeline.golden import bless
        return bless(args.config)
    if args.command == "dvc-yaml":
        return _cmd_dvc_yaml(args)
    return 2


def main(argv: list[str] | None = None) -> int:
    from pipeline import share_numba_cache
    share_numba_cache()  # before any stage imports numba: `all` and `dvc repro` reuse the tests' builds
    from pipeline.artefacts import ArtefactError
    from pipeline.config import ConfigError
    from pipeline.checkpoint import terminate_as_interrupt
    from pipeline.graph import StageError
    args = _parser().parse_args(argv)
    with terminate_as_interrupt():  # kill / a scheduler's SIGTERM stops a run as Ctrl-C does
        try:
            rc = _dispatch(args)
            sys.stdout.flush()  # here, not at exit: a reader gone before the flush is caught below
            return rc
        except (ConfigError, ArtefactError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError as exc:
            if _stdout_closed():  # `... | head` closed our output: stop quietly, as a killed writer would
                _silence_stdout()
                return 128 + signal.SIGPIPE
            print(f"error: {exc}", file=sys.stderr)  # another pipe (a worker's): say so
            return 2
        except OSError as exc:
            if exc.filename is None and exc.errno not in _WRITE_ERRNOS:  # not a file's: a connection, say
                print(f"error: {exc}", file=sys.stderr)
                return 2
            where = exc.filename or "the results folder"
            hint = ("the disk is full: free space and re-run; finished artefacts are intact"
                    if exc.errno == errno.ENOSPC else "choose a writable --results folder")
            print(f"error: cannot write {where}: {exc.strerror or exc} ({hint})", file=sys.stderr)
            return 2
        except KeyboardInterrupt as exc:
            from pipeline.checkpoint import Interrupted, stop_signal
            signum = stop_signal(exc)
            how = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
            if isinstance(exc, Interrupted):  # a stage with checkpoints wrote one, or had just finished
                print(f"{how}: {exc}; re-run the same command to resume", file=sys.stderr)
            elif args.command in ("all", "run", "study", "sweep"):  # commands that keep the stages they finished
                what = ("the variants that were running were not completed (their finished stages are kept)"
                        if args.command == "sweep" else
                        "the stage that was running was not completed (the stages finished before it are kept)")
                print(f"{how}: {what}; re-run the same command to go on", file=sys.stderr)
            else:
                print(how, file=sys.stderr)
            return 128 + signum
        except StageError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 4
        except Exception as exc:
            from pipeline.dem import InstabilityError
            if isinstance(exc, InstabilityError):
                print(f"error: simulation unstable: {exc}", file=sys.stderr)
                return 3
            raise
        return 2
