"""``gyro-ident estimate FILE``: the estimator offline on a CSV or an MCAP recording.

CSV: header ``tau,phi,theta`` (dimensionless time) or ``t,phi,theta`` (seconds; needs
``omega1_rad_s`` in the parameters), one sample per row, as data loggers write it: the
time column may be rounded, quantised to a clock tick or jittered; it is fitted to a
regular grid (fitted rate and largest residual are reported on stderr) and split into
segments at gaps (see :mod:`gyro_ident.offline.csv_input`). MCAP (a file starting with
the MCAP magic; a ``.mcap`` file without it is refused): the ``gyro/<id>/signals`` of a
recording (``gyro-ident record``), every gyro or those given by ``--gyro``, with the
parameters the recording stored unless ``--params`` is given.

The samples go through the same pipeline as the node
(:func:`gyro_ident.estimator.pipeline.step`) in chunks; each estimate is written as one
JSON line (``RateMessage``) or one CSV row (``--format csv``), the final estimate last.

``--output PATH`` is checked before any work: never the input file, never a directory, and
an existing file only with ``--overwrite``. The estimates are written to a uniquely named
temporary file beside PATH, renamed into place when the run succeeds and removed otherwise.
The parameters (``--params`` or those a recording stored) must be usable for estimation
(:func:`gyro_ident.protocol.params_check.physical_problems`: damping > 0, f0 ≠ 0, ...),
as the live estimator requires.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
from collections import Counter
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from pydantic import ValidationError

from gyro_ident.cli.pilot_args import add_pilot_args, readout_fields
from gyro_ident.errors import UsageError
from gyro_ident.estimator.methods import (
    DEFAULT_OUTPUT_DECIMATION,
    DEFAULT_WINDOW_PERIODS,
    METHODS,
    RATE_BANDWIDTHS_HELP,
    bandwidths_arg,
)
from gyro_ident.nodes.runtime import announce_compiling
from gyro_ident.params import GyroParams, load_params
from gyro_ident.protocol.keys import validate_gyro_id
from gyro_ident.protocol.params_check import physical_problems
from gyro_ident.validation import did_you_mean, format_validation_error, unknown_choice

__all__ = ["CSV_COLUMNS", "add_parser", "run"]

#: Columns of ``--format csv`` (RateMessage fields; ``warnings`` as codes joined by ';').
CSV_COLUMNS = ("gyro_id", "seq", "t", "time_unit", "omega_z", "omega_z_rad_s", "omega_z_std",
               "method", "sigma2_est", "a1", "a2", "psi1", "psi2", "omega_z_88",
               "omega_z_87", "omega_z_corrected", "quadrature", "c2_est", "q_factor",
               "sense_model", "warnings")
_MCAP_MAGIC = b"\x89MCAP"


def add_parser(subparsers: Any) -> None:
    """Register ``estimate``."""
    p = subparsers.add_parser("estimate", help="run the rate estimator on a CSV or MCAP file",
                              description=__doc__)
    p.add_argument("file", type=Path, help="CSV (tau,phi,theta or t,phi,theta) or .mcap")
    p.add_argument("--params", default=None,
                   help="parameter set name or file (required for CSV; MCAP: default the "
                        "recorded parameters)")
    p.add_argument("--window-periods", type=float, default=DEFAULT_WINDOW_PERIODS,
                   help="demodulation window in drive periods "
                        f"(default {DEFAULT_WINDOW_PERIODS:g})")
    p.add_argument("--chunk", type=int, default=4096, help="samples per chunk (default 4096)")
    p.add_argument("--every", type=int, default=DEFAULT_OUTPUT_DECIMATION,
                   help=f"print every k-th block's estimate (default {DEFAULT_OUTPUT_DECIMATION})")
    p.add_argument("--gyro-id", default="offline", help="gyro id in the output (CSV)")
    p.add_argument("--gyro", action="append", default=None, metavar="ID",
                   help="MCAP: estimate only this gyro (repeatable; default every gyro)")
    p.add_argument("--method", default=None, metavar="|".join(METHODS),
                   help=f"what is printed as omega_z (default {METHODS[0]})")
    p.add_argument("--format", choices=("jsonl", "csv"), default="jsonl",
                   help="output: JSON lines (default) or CSV")
    p.add_argument("--output", "-o", default=None, metavar="PATH",
                   help="write the estimates to PATH instead of stdout ('-': stdout; never "
                        "the input file; an existing PATH only with --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --output file (never the input)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="MCAP: read the complete chunks of a file left by a killed recorder")
    p.add_argument("--rate-bandwidths", type=bandwidths_arg, default=None, metavar="B,B,..",
                   help=RATE_BANDWIDTHS_HELP)
    add_pilot_args(p)
    p.set_defaults(func=run)


def _usable(prm: GyroParams, source: str) -> GyroParams:
    """``prm`` if the estimator can identify ωz with it (the live node's check,
    :func:`~gyro_ident.protocol.params_check.physical_problems`), else a UsageError naming
    ``source`` and every problem."""
    problems = physical_problems(prm)
    if problems:
        raise UsageError(f"{source}: not usable for estimation: {'; '.join(problems)}")
    return prm


def _output_path(args: argparse.Namespace) -> Path | None:
    """The checked ``--output`` path (None: stdout, also for ``-``), before any work: not
    empty, not a directory, in an existing writable directory, not the input file (even
    with ``--overwrite``), and not an existing file unless ``--overwrite``."""
    raw: str | None = args.output
    if raw is None or raw == "-":  # "-": standard output, as for any Unix tool
        return None
    if not raw:
        raise UsageError("--output: the path is empty")
    path = Path(raw)
    try:
        if raw.endswith(("/", os.sep)) or path.is_dir():
            raise UsageError(f"--output {raw}: is a directory; give a file name")
        parent = path.parent
        if not parent.is_dir():
            why = "is not a directory" if parent.exists() else "does not exist"
            raise UsageError(f"--output {raw}: {parent} {why}")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise UsageError(f"--output {raw}: directory {parent} is not writable")
        exists = path.exists()
        same = path.resolve() == args.file.resolve() or (
            exists and args.file.exists() and os.path.samefile(path, args.file))
        if same:
            raise UsageError(f"--output {raw}: is the input file {args.file}; the input is "
                             "never overwritten, write the estimates elsewhere")
        if exists and not path.is_file():
            raise UsageError(f"--output {raw}: exists and is not a regular file")
        if (exists or path.is_symlink()) and not args.overwrite:
            raise UsageError(f"--output {raw}: the file exists; give --overwrite to replace it")
    except OSError as err:
        raise UsageError(f"--output {raw}: {err.strerror or err}") from None
    except RuntimeError as err:  # a symbolic link loop (Path.resolve)
        raise UsageError(f"--output {raw}: {err}") from None
    return path


def _open_temporary(path: Path) -> tuple[IO[str], Path]:
    """A new, uniquely named file beside ``path`` (``<name>.<random>.part``, never an
    existing file), with the permissions a new file gets, and its path."""
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f"{path.name[:100]}.",
                                    suffix=".part")
    except OSError as err:
        raise UsageError(f"cannot write {path}: {err.strerror or err}") from None
    part = Path(name)
    try:
        mask = os.umask(0)
        os.umask(mask)
        os.fchmod(fd, 0o666 & ~mask)  # mkstemp's 0600 is for the scratch file only
        return os.fdopen(fd, "w", encoding="utf-8", newline=""), part
    except BaseException:
        os.close(fd)
        part.unlink(missing_ok=True)
        raise


def _config(prm: GyroParams, args: argparse.Namespace, stated: Any = None) -> Any:
    """The configuration of a gyro of model ``prm`` from the options and what its
    recording states (:func:`~gyro_ident.estimator.configuration.estimator_config`)."""
    from gyro_ident.estimator.configuration import estimator_config

    options: dict[str, Any] = dict(window_periods=args.window_periods,
                                   output_decimation=args.every, **readout_fields(args))
    if args.method is not None:
        options["method"] = args.method
    try:
        return estimator_config(options, prm, stated)
    except ValidationError as err:
        raise UsageError("invalid estimator settings: "
                         + format_validation_error(err, "option")) from None


def to_message_fields(est: Any, tally: dict[str, int]) -> dict[str, Any] | None:
    """The JSON-ready ``RateMessage`` of one pipeline estimate, through the one conversion
    of :func:`gyro_ident.protocol.rates.rate_message` (non-finite optional values become
    null and are counted in ``tally["nulled"]``; an estimate whose required value is not
    finite is left out and counted in ``tally["unpublishable"]``)."""
    from gyro_ident.protocol.rates import rate_message

    conv = rate_message(est)
    if conv.message is None:
        tally["unpublishable"] += 1
        return None
    tally["nulled"] += bool(conv.nulled)
    return conv.message.model_dump(mode="json")


class _Writer:
    """JSON lines or CSV rows of rate messages on one stream."""

    def __init__(self, stream: IO[str], fmt: str) -> None:
        self.stream = stream
        self.count = 0
        self._csv = csv.writer(stream, lineterminator="\n") if fmt == "csv" else None
        if self._csv is not None:
            self._csv.writerow(CSV_COLUMNS)

    def write(self, msg: dict[str, Any]) -> None:
        if self._csv is None:
            self.stream.write(json.dumps(msg, separators=(",", ":"), ensure_ascii=False) + "\n")
        else:
            row = {**msg, "warnings": ";".join(w["code"] for w in msg["warnings"])}
            self._csv.writerow(["" if row.get(c) is None else row[c] for c in CSV_COLUMNS])
        self.count += 1


def _csv_chunks(args: argparse.Namespace, prm: GyroParams) -> Iterator[Any]:
    """Read the CSV now (errors before any output); its chunks on the fitted grid, one
    segment after the other."""
    from gyro_ident.estimator.pipeline import Chunk
    from gyro_ident.offline.csv_input import read_signal_csv

    table = read_signal_csv(args.file)
    if table.time_unit == "s" and prm.omega1_rad_s is None:
        raise UsageError(f"{args.file}: time column 't' is in seconds but the parameters "
                         f"{args.params!r} give no omega1_rad_s; add it or use a 'tau' column")
    print(f"gyro-ident estimate: {table.describe(args.file)}", file=sys.stderr)

    def chunks() -> Iterator[Any]:
        seq = 0
        for seg in table.segments:
            for start in range(0, seg.count, args.chunk):
                stop = min(start + args.chunk, seg.count)
                a, b = seg.start + start, seg.start + stop
                yield Chunk(gyro_id=args.gyro_id, seq=seq, t0=seg.t0 + start * table.dt,
                            dt=table.dt, time_unit=table.time_unit, drive=table.phi[a:b],
                            sense=table.theta[a:b])
                seq += 1

    return chunks()


def _summaries(runs: Any) -> None:
    """One stderr line per gyro whose stream had rejected chunks or gaps."""
    for gid, st in runs.states.items():
        c = st.counters
        if c.rejected or c.gaps:
            print(f"gyro-ident estimate: gyro {gid}: {c.accepted} chunks accepted, "
                  f"{c.rejected} rejected, {c.gaps} gaps ({c.missing} chunks missing)",
                  file=sys.stderr)


def _is_mcap(path: Path) -> bool:
    """Whether ``path`` is an MCAP recording (its magic bytes); a ``.mcap`` file without
    them is refused as an empty or invalid recording, not read as a CSV."""
    try:
        with path.open("rb") as fh:
            head = fh.read(len(_MCAP_MAGIC))
    except OSError as err:
        raise UsageError(f"cannot read {path}: {err.strerror}") from None
    if head == _MCAP_MAGIC:
        return True
    if path.suffix.lower() == ".mcap":
        what = "the file is empty" if not head else "it does not start with the MCAP magic"
        raise UsageError(f"{path}: not a valid MCAP recording: {what}")
    return False


def _mcap_inputs(args: argparse.Namespace) -> tuple[Iterable[Any], dict[str, Any], Any]:
    """The recording's chunks, the configuration of each gyro estimated, and the one of
    any other gyro (``--params`` without ``--gyro``; else None)."""
    from gyro_ident.estimator.configuration import DeviceStatement
    from gyro_ident.offline.mcap_signals import (
        iter_signal_chunks,
        recorded_params_messages,
    )

    # one scan of the recording's metadata: devices, pilot tones, drive modes
    recorded = recorded_params_messages(args.file, allow_truncated=args.allow_truncated)
    stated = {g: DeviceStatement(m.pilot, m.drive_mode == "pll-agc", m.thermal_variance_rad2,
                                 m.c2_tolerance_rel) for g, m in recorded.items()}
    default = None
    if args.params is not None:
        given = _usable(load_params(args.params), f"--params {args.params}")
        if args.gyro:
            found = {g: given for g in args.gyro}
        else:  # every gyro of the recording, with or without recorded parameters
            found = {g: given for g in recorded}
            default = _config(given, args)
    else:
        found = {g: m.device() for g, m in recorded.items()}
    if args.gyro:
        missing = [g for g in args.gyro if g not in found]
        if missing:
            hint = did_you_mean(missing[0], recorded, list_known=False)
            raise UsageError(f"{args.file}: no parameters recorded for gyro(s) "
                             f"{', '.join(missing)}"
                             + (f" ({hint})" if hint else "") + "; give --params")
        found = {g: found[g] for g in args.gyro}
    if not found and default is None:
        raise UsageError(f"{args.file}: no parameter sets recorded; give --params")
    if args.params is None:  # the recorded devices of the gyros estimated
        found = {g: _usable(p, f"{args.file}: the recorded parameters of gyro {g}")
                 for g, p in found.items()}
    configs = {g: _config(p, args, stated.get(g)) for g, p in found.items()}
    bad: Counter[str] = Counter()
    chunks = iter_signal_chunks(args.file, allow_truncated=args.allow_truncated, bad=bad)

    def counted() -> Iterator[Any]:
        yield from chunks
        if bad:
            print(f"gyro-ident estimate: {sum(bad.values())} signal payloads did not decode "
                  f"({', '.join(f'{k} {v}' for k, v in sorted(bad.items()))})",
                  file=sys.stderr)

    return counted(), configs, default


def run(args: argparse.Namespace) -> int:
    """Run the pipeline over the file and write one record per estimate."""
    if args.chunk < 1 or args.every < 1:
        raise UsageError("--chunk and --every must be positive")
    if args.method is not None and args.method not in METHODS:
        raise UsageError("--method: " + unknown_choice("method", args.method, METHODS))
    try:
        validate_gyro_id(args.gyro_id)
    except ValueError as err:
        raise UsageError(f"--gyro-id: {err}") from None
    output = _output_path(args)
    from gyro_ident.estimator.warmup import warm_up_kernels
    from gyro_ident.offline.gyro_runs import GyroRuns

    default = None
    if _is_mcap(args.file):
        chunks, configs, default = _mcap_inputs(args)
    else:
        if args.params is None:
            raise UsageError(f"{args.file}: a CSV needs --params NAME|FILE")
        prm = _usable(load_params(args.params), f"--params {args.params}")
        configs = {args.gyro_id: _config(prm, args)}
        chunks = _csv_chunks(args, prm)
    out: IO[str]
    part: Path | None = None
    if output is None:
        out = sys.stdout
    else:  # written beside and renamed on success: a failed run never clobbers PATH
        out, part = _open_temporary(output)
    tally = {"nulled": 0, "unpublishable": 0}
    runs = GyroRuns(configs, default)
    seen = runs.seen
    ok = False
    try:
        writer = _Writer(out, args.format)
        pilots = any(c.pilot is not None for c in [*configs.values(), default] if c)
        for est in runs.estimates(chunks, lambda: announce_compiling(
                "gyro-ident estimate", warm_up_kernels(with_pilot=pilots))):
            msg = to_message_fields(est, tally)
            if msg is not None:
                writer.write(msg)
        _summaries(runs)
        ok = writer.count > 0
    finally:
        if part is not None:
            try:
                out.close()
                if ok and output is not None:
                    os.replace(part, output)
                    part = None
            except OSError as err:
                raise UsageError(f"cannot write {output}: {err.strerror or err}") from None
            finally:
                if part is not None:
                    part.unlink(missing_ok=True)
    if tally["nulled"] or tally["unpublishable"]:
        print(f"gyro-ident estimate: {tally['nulled']} estimate(s) with non-finite optional "
              f"values written as null, {tally['unpublishable']} with a non-finite required "
              "value left out", file=sys.stderr)
    if not seen:
        raise UsageError(f"{args.file}: no signal chunks (gyro/<id>/signals) in the recording")
    unseen = [g for g in configs if g not in seen]
    if unseen:  # MCAP: a --gyro the recording has no signals of
        hints = [did_you_mean(g, sorted(seen), list_known=False) for g in unseen]
        note = (f"{args.file}: no signals of gyro(s) {', '.join(unseen)} "
                f"(signals of: {', '.join(sorted(seen))})"
                + "".join(f"; {g}: {h}" for g, h in zip(unseen, hints, strict=True) if h))
        if writer.count == 0:
            raise UsageError(note)
        print(f"gyro-ident estimate: {note}", file=sys.stderr)
    if writer.count == 0:
        raise UsageError(f"{args.file}: too short for one {args.window_periods}-period window")
    return 0
