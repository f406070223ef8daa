"""Shared command-line helpers of :mod:`sb3_flatland.commands`: one-line errors with exit code 2, level, seed and
KEY=VALUE parsing, the options several commands share (the simulator's, the backend's), the command line recorded
beside a result and the report tail that writes it."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Callable, Mapping, NoReturn, Sequence

from sb3_flatland.errors import Sb3FlatlandError


class ArgumentParser(argparse.ArgumentParser):
    """``argparse`` parser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def fail(prog: str, message: str) -> NoReturn:
    """Print one error line and exit 2."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(2)


def interrupt_on_termination() -> None:
    """Make SIGTERM (a scheduler, ``kill``) and SIGINT raise :class:`KeyboardInterrupt`, so a long job
    saves what it has like Ctrl-C does.

    Both signals are also unblocked: a job started by a supervisor that blocks or ignores them (seen
    in CI-like background runs) would otherwise never notice them and run on.
    """
    import signal

    def _interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM, signal.SIGINT})


def add_sim_options(parser: argparse.ArgumentParser, note: str = "", decision_set: bool = True, shield: bool = True) -> None:
    """The simulator's options: ``--decision-set SET`` (default ``signals``, the known sets in its help) and
    ``--shield``, each where its flag is set; read them with :func:`sim_options`.

    :param note: appended to the default in ``--decision-set``'s help.
    """
    from sb3_flatland.sim.decision_sets import DECISION_SETS, DEFAULT_DECISION_SET

    if decision_set:
        parser.add_argument("--decision-set", default=DEFAULT_DECISION_SET, metavar="SET",
                            help="where on-map trains are asked: " + "; ".join(f"{k}: {v}" for k, v in DECISION_SETS.items())
                            + f" (default {DEFAULT_DECISION_SET}{note})")
    if shield:
        parser.add_argument("--shield", action="store_true",
                            help="run under the shield: moves onto track an oncoming train will use before the mover can be "
                            "held again are masked (records are named CONTROLLER@shield)")


def sim_options(prog: str, args: argparse.Namespace):
    """The :class:`~sb3_flatland.sim.options.SimOptions` of the options of :func:`add_sim_options` (the defaults for
    those the command does not have); an unknown ``--decision-set`` is one error line and exit 2."""
    from sb3_flatland.sim.decision_sets import DECISION_SETS, DEFAULT_DECISION_SET
    from sb3_flatland.sim.options import SimOptions

    name = getattr(args, "decision_set", DEFAULT_DECISION_SET)
    if name not in DECISION_SETS:
        fail(prog, f"unknown --decision-set {name!r}; known: {', '.join(DECISION_SETS)}")
    return SimOptions(decision_set=name, shield=bool(getattr(args, "shield", False)))


def add_backend_options(parser: argparse.ArgumentParser, workers: int, workers_help: str, runs: str, note: str = "") -> None:
    """``--workers N``, ``--backend {local,ray}`` and ``--address HOST:PORT``; check them with :func:`check_backend_options`.

    :param workers: ``--workers``' default.
    :param workers_help: what the workers are (``parallel worker processes``).
    :param runs: what runs on the backend (``the episodes``).
    :param note: appended to ``--backend``'s help.
    """
    from sb3_flatland.parallel import BACKENDS

    parser.add_argument("--workers", type=positive_int, default=workers,
                        help=f"{workers_help} (default {workers}); with --backend ray and no --address, the CPUs of "
                        "the local Ray instance")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help=f"where {runs} run: local processes (default) or ray (needs pip install -e '.[ray]'){note}")
    parser.add_argument("--address", metavar="HOST:PORT",
                        help="with --backend ray: the Ray cluster's head (default: start a local Ray instance)")


def check_backend_options(prog: str, args: argparse.Namespace, connect: bool = False) -> None:
    """Exit 2 with one line for an ``--address`` without ``--backend ray``; with ``connect``, also connect to the Ray
    cluster (or start the local instance) now, so that a missing Ray or an unreachable ``--address`` is one line and
    exit 2 before anything is written."""
    if args.address is not None and args.backend != "ray":
        fail(prog, "--address needs --backend ray")
    if connect and args.backend == "ray":
        from sb3_flatland.parallel import connect_ray

        try:
            connect_ray(args.address, args.workers)
        except Sb3FlatlandError as exc:
            fail(prog, str(exc))


def write_outputs(outputs: Mapping[Path | str, str | Callable[[Path], object] | None], shown: str | None = None) -> None:
    """The tail of a report command: write ``outputs`` in order (their folders made), print ``shown`` (the table),
    then one line naming the files.

    :param outputs: ``{path: what}``: a str is the file's text (``OUT.md``, whose provenance names
        :func:`command_line`), a callable writes the file at the path it is given (``OUT.png``), None names a file
        written already (the records, ``OUT.csv``).
    """
    written = []
    for path, what in outputs.items():
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(what, str):
            path.write_text(what)
        elif what is not None:
            what(path)
        written.append(str(path))
    if shown is not None:
        print(shown)
    print("wrote " + (", ".join(written[:-1]) + " and " if len(written) > 1 else "") + written[-1])


def parse_levels(values: Sequence[str]) -> list[int | str]:
    """``["0-4"]``, ``["0,2"]`` or ``["0", "3"]`` -> level ids, order kept, duplicates dropped; a level file (a path
    ending in ``.pkl`` / ``.mpk``, :func:`~sb3_flatland.levels.is_level_file`) is kept whole, as given."""
    from sb3_flatland.levels import is_level_file

    out: list[int | str] = []
    for v in values:
        if is_level_file(str(v)):  # a path may hold "-" or ",": it is not a list of ids
            out.append(str(v))
            continue
        for part in str(v).split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part[1:]:
                a, b = part.split("-", 1)
                if not (a.isdigit() and b.isdigit()) or int(a) > int(b):
                    raise ValueError(f"bad level range {part!r}; use e.g. 0-4")
                out.extend(range(int(a), int(b) + 1))
            elif part.isdigit():
                out.append(int(part))
            else:
                raise ValueError(f"bad level {part!r}; use ids 0-4, lists 0,2 or ranges 0-4")
    return list(dict.fromkeys(out))


def level_option(prog: str, values: Sequence[str]) -> list[int | str]:
    """The ``--levels`` of a script: :func:`parse_levels`, each a known level or a level file saved by Flatland's
    ``RailEnvPersister`` (given by its record name ``PATH#DIGEST``, :class:`~sb3_flatland.levels.FileLevel`, so that it
    matches its records); else one error line and exit 2."""
    from sb3_flatland.levels import LEVELS, get_level

    try:
        levels = parse_levels(values)
    except ValueError as exc:
        fail(prog, str(exc))
    out: list[int | str] = []
    for lv in levels:
        if isinstance(lv, str):
            try:
                out.append(get_level(lv).name)
            except Sb3FlatlandError as exc:
                fail(prog, str(exc))
        elif lv not in LEVELS:
            fail(prog, f"unknown level {lv}; known levels: {', '.join(map(str, LEVELS))} or a level file (.pkl, .mpk)")
        else:
            out.append(lv)
    return out


def level_id_or_file(text: str) -> int | str:
    """argparse type of a single ``--level``: a level id >= 0, or a level file's record name (``PATH#DIGEST``,
    :class:`~sb3_flatland.levels.FileLevel`); a bad file is the file's error."""
    from sb3_flatland.levels import get_level, is_level_file

    if is_level_file(text):
        try:
            return get_level(text).name
        except Sb3FlatlandError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return non_negative_int(text)


def add_speed_profile_option(parser: argparse.ArgumentParser) -> None:
    """``--speed-profile NAME``: the levels' speed profile (:data:`~sb3_flatland.levels.SPEED_PROFILES`); check it with
    :func:`with_speed_profile`."""
    from sb3_flatland.levels import SPEED_PROFILES

    parser.add_argument("--speed-profile", default="constant", metavar="PROFILE",
                        help=f"the trains' speeds: {', '.join(SPEED_PROFILES)} (default constant: every train at speed 1, "
                        "the paper's levels; fractional: speeds 1, 1/2, 1/3, 1/4 in equal shares, the 2020 challenge's; "
                        "records name the level N-PROFILE)")


def with_speed_profile(prog: str, levels: Sequence, profile: str) -> list:
    """``levels`` (ids) under the speed profile ``profile``: the ids themselves for ``constant``, else the names
    :meth:`~sb3_flatland.levels.Level.with_speed_profile` gives (``"N-PROFILE"``, which
    :func:`~sb3_flatland.levels.get_level` resolves); an unknown profile or level is one error line and exit 2."""
    from sb3_flatland.levels import SPEED_PROFILES, get_level

    if profile not in SPEED_PROFILES:
        fail(prog, f"unknown --speed-profile {profile!r}; known: {', '.join(SPEED_PROFILES)}")
    if profile == "constant":
        return list(levels)
    try:
        return [get_level(lv).with_speed_profile(profile).name for lv in levels]
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))


def one_level(prog: str, value: object):
    """The :class:`~sb3_flatland.levels.Level` of a script's ``--level``; else one error line and exit 2."""
    from sb3_flatland.levels import get_level

    try:
        return get_level(value)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))


def _int_at_least(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum}")
    return value


def probability(text: str) -> float:
    """An argparse type: a float in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability in [0, 1]")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def key_value_pairs(prog: str, option: str, items: Sequence[str], form: str) -> dict[str, str]:
    """Values of a repeatable ``KEY=VALUE`` option -> ``{KEY: VALUE}`` (a later KEY wins).

    :param form: how the option is written in the error, e.g. ``SPEC=NAME``.
    A value without ``=`` or with an empty side is one error line and exit 2.
    """
    pairs = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key or not value:
            fail(prog, f"{option} {item!r} must be {form}")
        pairs[key] = value
    return pairs


def command_line(script: str, argv: Sequence[str] | None) -> str:
    """The shell command that ran ``script`` (a path) with ``argv`` (default: ``sys.argv[1:]``),
    quoted so that it can be pasted back; recorded beside every result."""
    args = sys.argv[1:] if argv is None else argv
    return f"python scripts/{Path(script).name} " + " ".join(shlex.quote(str(a)) for a in args)


__all__ = [
    "ArgumentParser", "Sb3FlatlandError", "add_backend_options", "add_sim_options", "check_backend_options", "command_line", "fail",
    "interrupt_on_termination", "key_value_pairs", "level_id_or_file", "level_option", "non_negative_int", "parse_levels", "positive_int", "probability", "sim_options",
    "write_outputs",
]
