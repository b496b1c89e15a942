"""The ``hands`` command line.

``hands list | reproduce | tables | validate | ui | model``. Bad input (a malformed spec, a missing data or model
file, a wrong option value) is printed as one line and exits with code 2; failed rows exit with 1; Ctrl-C exits
with 130 after saving what finished. Heavy modules (torch, lightning, mlflow) are imported only by the commands
that need them, so ``hands --help`` and ``hands list`` answer at once.
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
from pathlib import Path

from hands import __version__
from hands.errors import HandsError


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--root", metavar="DIR", help="project folder (default: $HANDS_ROOT or the nearest with experiments/)"
    )


def _tracking(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tracking-uri",
        metavar="URI",
        help="MLflow store (default: $MLFLOW_TRACKING_URI, else sqlite:///<root>/.hands/mlflow.db)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hands",
        description="Regenerate the tables of the thesis on 3D hand reconstruction, every run logged to MLflow.",
        epilog="Quick start: hands list; hands reproduce --all --profile smoke; hands ui",
    )
    parser.add_argument("--version", action="version", version=f"hands {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("list", help="tables, their papers, rows and last reproduction")
    _common(p)

    p = sub.add_parser("reproduce", help="train and evaluate the rows of tables and regenerate them")
    _common(p)
    p.add_argument("tables", nargs="*", metavar="ID", help="table ids, e.g. 4.1 4.2")
    p.add_argument("--all", action="store_true", help="every table that has a spec")
    profiles = ("tiny", "smoke", "full", "paper")
    p.add_argument("--profile", default="smoke", choices=profiles, help="budget (default smoke)")
    p.add_argument("--rows", metavar="REGEX", help="only (re)compute rows whose name matches")
    p.add_argument("--seeds", type=int, metavar="N", help="number of seeds (default: the profile's)")
    p.add_argument(
        "--set",
        dest="sets",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="override config keys for every row, e.g. --set trainer.accelerator=gpu trainer.devices=4",
    )
    p.add_argument("--data", type=Path, metavar="DIR", help="run on your data (the paper's dataset format)")
    p.add_argument("--hand-model", metavar="PATH", help="a MANO_RIGHT.pkl / MANO_LEFT.pkl (default: built-in hand)")
    _tracking(p)
    p.add_argument("--dry-run", action="store_true", help="print what would run and what is reused, run nothing")
    p.add_argument("--force", action="store_true", help="recompute selected rows even if finished runs exist")
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="train up to N rows at once, in N processes that share the store and split the CPU cores "
        "(default: the profile's jobs, at most the CPU cores: 2 for smoke and full, else 1)",
    )
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)

    p = sub.add_parser("tables", help="re-render tables from the MLflow store without training")
    _common(p)
    p.add_argument("tables", nargs="*", metavar="ID")
    _tracking(p)

    p = sub.add_parser("validate", help="validate experiment specs without running anything")
    _common(p)
    p.add_argument("tables", nargs="*", metavar="ID")

    p = sub.add_parser("ui", help="start the MLflow UI on the project's store (127.0.0.1)")
    _common(p)
    p.add_argument("--port", type=int, default=5000)
    _tracking(p)

    from hands import model_cli, track_cli

    model_cli.add_parser(sub)
    track_cli.add_parser(sub)
    return parser


def cmd_list(args) -> int:
    from hands.harness.project import find_project
    from hands.harness.spec import available_specs, load_spec
    from hands.harness.tables import describe, summaries
    from hands.registry import THESIS_PAPERS, THESIS_TABLES, papers

    project = find_project(args.root)
    found = available_specs(project.experiments)
    registered = papers()
    ids = list(THESIS_TABLES) + [t for t in found if t not in THESIS_TABLES]
    lines = [f"{'table':<7} {'paper':<22} {'rows':>4}  last reproduction"]
    bad = 0
    for table in ids:
        paper_name, _ = THESIS_TABLES.get(table, ("?", ""))
        chapter = THESIS_PAPERS.get(paper_name, (0, ""))[0]
        if table not in found:
            why = "paper not implemented yet" if paper_name not in registered else "no spec yet"
            lines.append(f"{table:<7} {f'{paper_name} (ch. {chapter})':<22} {'-':>4}  not yet reproducible ({why})")
            continue
        try:
            spec = load_spec(found[table])
        except HandsError as exc:
            bad += 1
            lines.append(f"{table:<7} {'?':<22} {'-':>4}  invalid spec: {exc}")
            continue
        label = f"{spec.paper.name} (ch. {spec.paper.chapter})" if spec.paper.chapter else spec.paper.name
        made = summaries(project.tables, table)  # tables/ (full) and tables/<profile>/, highest profile first
        last = describe(made[0]) if made else "never reproduced"
        if len(made) > 1:
            last += " · also " + ", ".join(f"{s.get('profile')} (claims {s.get('score')})" for s in made[1:])
        lines.append(f"{table:<7} {label:<22} {len(spec.rows):>4}  {last}")
    print("\n".join(lines))
    return 2 if bad else 0


def cmd_reproduce(args) -> int:
    from hands.harness.project import find_project
    from hands.harness.runner import Options, reproduce
    from hands.harness.spec import MAX_JOBS

    if args.all and args.tables:
        raise HandsError("give table ids or --all, not both")
    opts = Options(
        tables=args.tables,
        all=args.all,
        profile=args.profile,
        rows=args.rows,
        seeds=args.seeds,
        sets=args.sets,
        data=args.data,
        hand_model=args.hand_model,
        tracking_uri=args.tracking_uri,
        dry_run=args.dry_run,
        force=args.force,
        command="hands " + shlex.join(sys.argv[1:]),
        jobs=args.jobs,
        worker=args.worker,
        argv=list(getattr(args, "argv", sys.argv[1:])),
    )
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise HandsError(f"--jobs {args.jobs}: must be between 1 and {MAX_JOBS}")
    return reproduce(find_project(args.root), opts)


def cmd_tables(args) -> int:
    from hands.harness.project import find_project
    from hands.harness.runner import render_from_store

    return render_from_store(find_project(args.root), args.tables, args.tracking_uri)


def cmd_validate(args) -> int:
    from hands.harness.project import find_project
    from hands.harness.runner import load_specs

    project = find_project(args.root)
    specs = load_specs(project, args.tables, all_tables=not args.tables)
    for spec in specs:
        runnable = sum(1 for r in spec.rows if not r.published_only)
        print(f"{spec.path}: ok ({runnable} rows to run, {len(spec.columns)} columns, {len(spec.claims)} claims)")
    return 0


# The MLflow server's guard: the first process of the server's own process group. It dies with `hands ui` (Linux:
# PR_SET_PDEATHSIG; elsewhere: it polls its parent) and then kills the whole group, so that no server is left
# behind even after `kill -9` of `hands ui`. argv: the pid of `hands ui`, then the server's command.
_UI_GUARD = """
import ctypes, os, signal, subprocess, sys, threading, time
parent, cmd = int(sys.argv[1]), sys.argv[2:]
def stop(*_):
    os.killpg(0, signal.SIGKILL)
signal.signal(signal.SIGTERM, stop)
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
except Exception:
    pass
def watch():
    while os.getppid() == parent:
        time.sleep(0.5)
    stop()
threading.Thread(target=watch, daemon=True).start()
sys.exit(subprocess.call(cmd))
"""


def _port_free(port: int) -> bool:
    """Whether 127.0.0.1:``port`` can be bound (as the server binds it, with SO_REUSEADDR)."""
    import socket

    with socket.socket() as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def cmd_ui(args) -> int:
    """``hands ui``: the MLflow UI on the project's store, bound to 127.0.0.1, until Ctrl-C or SIGTERM.

    The server runs in its own process group under a guard (see ``_UI_GUARD``); stopping ``hands ui`` kills the
    group within ~1 s, and a killed ``hands ui`` takes the server with it. A port in use is one line, exit 2.
    """
    import os
    import signal
    import subprocess

    from hands.harness.project import find_project

    project = find_project(args.root)
    uri = project.tracking_uri(args.tracking_uri)
    if not 0 < args.port < 65536:
        raise HandsError(f"--port {args.port}: expected a port number between 1 and 65535")
    if not _port_free(args.port):
        raise HandsError(
            f"--port {args.port}: 127.0.0.1:{args.port} is already in use (another `hands ui` or MLflow server?); "
            "choose another port"
        )
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri, "--host", "127.0.0.1"]
    cmd += ["--port", str(args.port), "--workers", "1"]
    if uri.startswith("sqlite:"):
        from hands.harness.tracking import Tracker

        Tracker(uri, project.artifact_root)  # create (under the lock) or repair the store before the server reads it
        cmd += ["--default-artifact-root", project.artifact_root.resolve().as_uri()]
    from hands.harness.tracking import redact_uri

    # MLflow 3's UI opens in its GenAI mode unless the URL (or the browser's last choice) asks for machine learning
    url = f"http://127.0.0.1:{args.port}/#/experiments?workflowType=machine_learning"
    print(f"MLflow UI for {redact_uri(uri)} at {url}  (Ctrl-C to stop)", flush=True)
    proc = subprocess.Popen([sys.executable, "-c", _UI_GUARD, str(os.getpid()), *cmd], start_new_session=True)

    def _stop(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for sig, wait in ((signal.SIGTERM, 1.0), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(proc.pid, sig)
                proc.wait(timeout=wait)
                break
            except ProcessLookupError:
                break
            except subprocess.TimeoutExpired:
                continue
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the guard is gone; nothing of its group may outlive it
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)  # tearing down the interpreter (mlflow is imported) takes seconds on a loaded machine


def cmd_model(args) -> int:
    from hands import model_cli

    return model_cli.run(args)


def cmd_track(args) -> int:
    from hands import track_cli

    return track_cli.run(args)


COMMANDS = {
    "list": cmd_list,
    "reproduce": cmd_reproduce,
    "tables": cmd_tables,
    "validate": cmd_validate,
    "ui": cmd_ui,
    "model": cmd_model,
    "track": cmd_track,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else sys.argv[1:]  # for the workers of `reproduce --jobs`
    if not args.command:
        parser.print_help()
        return 0
    try:
        return COMMANDS[args.command](args)
    except HandsError as exc:
        print(f"hands: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `hands model info | head -3`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt as exc:  # Ctrl-C (130) or SIGTERM (143, see hands.harness.runner.Interrupted)
        code = getattr(exc, "exit_code", 130)
        what = "terminated (SIGTERM)" if code == 143 else "interrupted"
        print(
            f"hands: {what}; finished rows are saved in the MLflow store, rerun the same command to resume",
            file=sys.stderr,
        )
        return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
