"""Command-line interface: ``study`` / ``python -m study``.

Every user error ends with one line on stderr naming the field and what is allowed, exit status 2,
no traceback, and no output file written.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from study.common.errors import InputError

if TYPE_CHECKING:
    from study.patient.patients import Patient

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a single line (argparse prints usage + message)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def parse_time(text: str, field: str) -> int:
    """Minutes since 00:00 of day 1 from ``"MINUTES"`` or ``"HH:MM"`` (on day 1)."""
    m = re.fullmatch(r"(\d{1,2}):(\d{2})", text.strip())
    if m:
        hh, mm = int(m.group(1)), int(m.group(2))
        if hh > 23 or mm > 59:
            raise InputError(field, f"time {text!r}: HH:MM must be 00:00-23:59")
        return hh * 60 + mm
    try:
        value = float(text)
    except ValueError:
        raise InputError(field, f"time {text!r}: use minutes since the start or HH:MM") from None
    if not value.is_integer() or value < 0:
        raise InputError(field, f"time {text!r}: minutes must be a whole number >= 0")
    return int(value)


def parse_event(text: str, field: str) -> tuple[int, float]:
    """``T=AMOUNT`` -> (minute, amount)."""
    if "=" not in text:
        raise InputError(field, f"{text!r}: expected T=AMOUNT, e.g. 07:30=50")
    t, _, amount = text.partition("=")
    try:
        value = float(amount)
    except ValueError:
        raise InputError(field, f"{text!r}: amount {amount!r} is not a number") from None
    if not (value > 0 and value < float("inf")):
        raise InputError(field, f"{text!r}: amount must be a positive number")
    return parse_time(t, field), value


def parse_number(
    text: str, field: str, lo: float, hi: float, *, integer: bool = False, words: tuple[str, ...] = ()
) -> float | int | None:
    """A number typed by a user, checked to lie in ``[lo, hi]``; one of ``words`` gives None.
    With ``integer`` the value is parsed and returned as an ``int`` (exact for large seeds).

    Raises
    ------
    InputError
        Naming ``field`` and what is allowed.
    """
    allowed = f"{'a whole number' if integer else 'a number'} in [{lo:g}, {hi:g}]"
    if words:
        allowed += " or " + " or ".join(repr(w) for w in words)
    if text.strip().lower() in words:
        return None
    try:
        value: float | int = int(text) if integer else float(text)
    except ValueError:
        raise InputError(field, f"{text!r}: must be {allowed}") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(field, f"{text!r}: must be {allowed}")
    return value


#: the patient of ``study run`` when none is named
DEFAULT_PATIENT = "adult#001"
#: the help of ``--patient-file`` (study run, study simulate)
PATIENT_FILE_HELP = (
    "CSV file of the user's own patients, one row each with the columns `study patients --full` "
    "writes (Name, x0_ 1 to x0_13, the model parameters, CR, CF, Age, TDI); --patient, then "
    "required, names its row (default: the suite's table of 30)"
)


def add_patient_options(parser: argparse.ArgumentParser, *, required: bool) -> None:
    """``--patient`` (required, or adult#001 by default) and ``--patient-file``."""
    parser.add_argument(
        "--patient",
        required=required,
        default=None,
        help="virtual patient, e.g. adult#001 (see study patients); "
        + ("required" if required else "default adult#001"),
    )
    parser.add_argument("--patient-file", metavar="CSV", default=None, help=PATIENT_FILE_HELP)


def cli_patient(name: str | None, patient_file: str | None) -> str | Patient:
    """The patient of ``--patient`` / ``--patient-file``: the table's name as given (checked;
    adult#001 when none is given), or the row of that name of the user's file as a
    :class:`~study.patient.patients.Patient`. Raises :class:`InputError` (field ``patient``),
    also for a file without a name (the table's default name would not be the file's)."""
    from study.patient.patients import Patient, load_patient

    if patient_file is None:
        load_patient(name or DEFAULT_PATIENT)
        return name or DEFAULT_PATIENT
    if name is None:
        raise InputError("patient", f"--patient-file {patient_file}: give --patient, the Name of its row")
    return Patient.from_csv(patient_file, name)


def _cgm_seed(noise: str, seed: str) -> int | None:
    """The CGM noise seed of ``study simulate``: ``--cgm-noise on`` takes ``--seed`` (as ``study
    run`` does), ``off`` gives a noise-free sensor, and a number is the seed itself."""
    if noise.strip().lower() == "on":
        return int(parse_number(seed, "seed", 0, 2**63 - 1, integer=True))  # type: ignore[arg-type]
    value = parse_number(noise, "cgm-noise", 0, 2**63 - 1, integer=True, words=("off",))
    return None if value is None else int(value)


def _positive_float(field: str) -> Callable[[str], float]:
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{field}: {text!r} is not a number") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{field}: {text!r} must be a positive number")
        return v

    return conv


def _cmd_simulate(args: argparse.Namespace) -> int:
    from study.common.atomic import write_csv
    from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
    from study.sim.scenario import Bolus, Meal

    meals = tuple(Meal(*parse_event(m, "meal")) for m in args.meal)
    boluses = tuple(Bolus(*parse_event(b, "bolus")) for b in args.bolus)
    basal = args.basal
    if basal is not None and not (0 <= basal < float("inf")):
        raise InputError("basal", f"{basal}: must be a finite rate >= 0 U/min")
    cfg = OpenLoopConfig(
        patient=cli_patient(args.patient, args.patient_file),
        days=args.days,
        meals=meals,
        boluses=boluses,
        basal_u_per_min=basal,
        sensitivity=args.sensitivity,
        cgm_seed=_cgm_seed(args.cgm_noise, args.seed),
    )
    out = Path(args.out)
    if out.is_dir():
        raise InputError("out", f"{out} is a folder: give a file name, e.g. run.csv")
    if out.exists() and not args.force:
        raise InputError("out", f"{out} already exists: pass --force to replace it, or choose another name")
    frame = simulate_open_loop(cfg)
    try:
        write_csv(frame, out, replace=args.force)  # parents created; a complete file or none
    except FileExistsError:
        raise InputError(
            "out", f"{out} was written by another run meanwhile: pass --force to replace it"
        ) from None
    except OSError as exc:
        raise InputError("out", f"{args.out}: not writable ({exc.strerror or exc})") from None
    return 0


def _cmd_patients(args: argparse.Namespace) -> int:
    from study.patient.patients import Patient, load_patient, patient_names

    if args.full:
        import csv

        rows = [Patient.named(n).to_row() for n in patient_names()]
        writer = csv.DictWriter(sys.stdout, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: repr(v) if isinstance(v, float) else v for k, v in r.items()} for r in rows)
        return 0
    print("name,BW_kg,Gb_mg_dl,basal_U_per_min,CR_g_per_U")
    for n in patient_names():
        p = load_patient(n)
        print(f"{n},{p.BW:g},{p.Gb:g},{p.basal_u_per_min:.5f},{p.CR:g}")
    return 0


def _cmd_profiles(args: argparse.Namespace) -> int:
    from study.patient.sensitivity import builtin_profiles

    for name, prof in builtin_profiles().items():
        nodes = ", ".join(
            f"{int(h):02d}:{round(h % 1 * 60):02d} k_IS {v:g}"
            for h, v in zip(prof.hours, prof.levels, strict=True)
        )
        print(f"{name}: {nodes} (smooth transitions over {prof.transition_h:g} h)")
    return 0


def _add_simulate(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sim = sub.add_parser(
        "simulate",
        help="open-loop simulation of one virtual patient",
        description="Open-loop simulation: fixed basal, given meals and boluses; one CSV row per minute.",
    )
    add_patient_options(sim, required=True)
    sim.add_argument(
        "--days", type=_positive_float("days"), default=1.0, help="length in days, a number > 0 (default 1)"
    )
    sim.add_argument(
        "--meal",
        action="append",
        default=[],
        metavar="T=GRAMS",
        help="meal of GRAMS g carbohydrate at T (minutes since the start, or HH:MM on day 1); "
        "repeatable (default: no meals)",
    )
    sim.add_argument(
        "--bolus",
        action="append",
        default=[],
        metavar="T=UNITS",
        help="insulin bolus of UNITS U at T (as for --meal); repeatable (default: no boluses)",
    )
    sim.add_argument(
        "--basal",
        type=float,
        default=None,
        metavar="U_PER_MIN",
        help="basal rate in U/min, >= 0 (default: the patient's own)",
    )
    sim.add_argument(
        "--sensitivity",
        default="constant",
        help="k_IS profile: a name from study profiles or a CSV file hour,k_is (default constant)",
    )
    sim.add_argument(
        "--cgm-noise",
        default="off",
        metavar="on|off|SEED",
        help="CGM noise: on (seeded by --seed, as in study run), off (the true glucose), or a seed "
        "itself (default off)",
    )
    sim.add_argument(
        "--seed",
        default="1",
        help="seed of the CGM noise with --cgm-noise on, a whole number >= 0 (default 1)",
    )
    sim.add_argument(
        "--out",
        required=True,
        metavar="FILE.csv",
        help="output CSV, one row per minute; parent folders are created; an existing file is refused "
        "unless --force",
    )
    sim.add_argument("--force", action="store_true", help="replace an existing --out file (default: refuse)")
    sim.set_defaults(func=_cmd_simulate)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with all subcommands."""
    parser = _Parser(prog="study", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    _add_simulate(sub)
    what = "list the 30 virtual patients (weight, fasting glucose, basal, CR) as CSV on stdout"
    pat = sub.add_parser("patients", help=what, description=what[0].upper() + what[1:] + ".")
    pat.add_argument(
        "--full",
        action="store_true",
        help="every parameter, basal state and therapy setting, one row per patient: the form that "
        "--patient-file of study run and study simulate reads (edit a row, or add one, and pass the file)",
    )
    pat.set_defaults(func=_cmd_patients)
    what = "list the named insulin-sensitivity profiles (clock time and k_IS) as CSV on stdout"
    prof = sub.add_parser("profiles", help=what, description=what[0].upper() + what[1:] + ".")
    prof.set_defaults(func=_cmd_profiles)

    from study.cli.run import add_run_commands

    add_run_commands(sub)
    ident = sub.add_parser(
        "identify",
        add_help=False,
        help="identify the controller model of patients from designed open-loop experiments "
        "(its own options: study identify --help)",
    )
    ident.set_defaults(func=lambda _: 2)  # reached only through main(), which hands it over
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:1] == ["identify"]:  # its own command line, options and help
        from study.identification.cli import main as identify

        return identify(words[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except InputError as exc:
        sys.stderr.write(f"study {args.command}: error: {exc}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write("study: interrupted\n")
        return 130
    except BrokenPipeError:
        # the reader closed the pipe (``study patients | head``): what it wanted is printed; point
        # stdout at /dev/null so that the interpreter's final flush does not fail a second time
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
