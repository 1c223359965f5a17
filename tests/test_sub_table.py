"""``gyro-ident sub --table``: every column names its unit under its name, and the rate
and its std sit in the same unit (rad/s when ω1 is known, else both dimensionless).

Expected cells come from the test's own messages: Ωz = ωz ω1 (9) and std(Ωz) = ω1 std(ωz)
with the test's ω1, never from the table code. The last test runs the real command as a
subprocess against a Zenoh publisher of this process on a loopback port.
"""

from __future__ import annotations

import io
import json
import math
import subprocess
from typing import Any

import pytest
import zenoh

from gyro_ident.cli.sub import (
    RateTable,
    _show,
    format_sample,
    format_samples,
    table_header,
    table_row,
    table_units,
)
from gyro_ident.protocol.messages import RateBatch, RateMessage, RateWarning
from tests.router_process import gyro_ident_command, has_match, stop_process, wait_for

W1 = 2 * math.pi * 1000.0  # ω1 of the test's gyro, rad/s


def rate(gyro_id: str = "g1", omega_z: float = 4e-4, std: float = 2.5e-7,
         omega1: float | None = W1, **extra: Any) -> dict[str, Any]:
    """A rate message as ``sub`` receives it (the JSON object)."""
    msg = RateMessage(gyro_id=gyro_id, seq=7, t=1.25 if omega1 else 7853.98,
                      time_unit="s" if omega1 else "tau", omega_z=omega_z,
                      omega_z_rad_s=omega_z * omega1 if omega1 else None, omega_z_std=std,
                      a1=0.01, a2=1e-5, psi1=0.1, psi2=0.2, sigma2_est=3.5e-5,
                      method="dynamic", **extra)
    return msg.model_dump(mode="json")


def split_header(header: str) -> list[tuple[str, str]]:
    """(name, [unit]) per column of a two-line header."""
    names, units = header.split("\n")
    return list(zip(names.split(), units.split(), strict=True))


def cells(header: str, row: str) -> dict[str, str]:
    return dict(zip([n for n, _ in split_header(header)], row.split(), strict=True))


def test_every_column_names_its_unit_rad_s() -> None:
    msg = rate()
    units = table_units(msg, W1)
    cols = split_header(table_header(units))
    assert [n for n, _ in cols] == ["gyro_id", "seq", "t", "omega_z", "omega_z_std",
                                    "sigma2_est", "method", "warnings"]
    assert all(u.startswith("[") and u.endswith("]") and len(u) > 2 for _, u in cols)
    unit = dict(cols)
    assert unit["t"] == "[s]"
    assert unit["omega_z"] == unit["omega_z_std"] == "[rad/s]"
    assert unit["sigma2_est"] == "[dimensionless]"


def test_rad_s_row_converts_the_std_with_the_rate() -> None:
    msg = rate(omega_z=4e-4, std=2.5e-7)
    header = table_header(table_units(msg, W1))
    c = cells(header, table_row(msg, W1))
    assert float(c["omega_z"]) == pytest.approx(4e-4 * W1, rel=1e-5)  # 2.51327 rad/s
    assert float(c["omega_z_std"]) == pytest.approx(2.5e-7 * W1, rel=1e-3)  # 1.571e-3
    assert float(c["sigma2_est"]) == pytest.approx(3.5e-5, rel=1e-3)
    assert float(c["t"]) == pytest.approx(1.25)


def test_without_omega1_both_dimensionless() -> None:
    msg = rate(omega1=None, omega_z=4e-4, std=2.5e-7)
    units = table_units(msg, None)
    unit = dict(split_header(table_header(units)))
    assert unit["t"] == "[τ]"
    assert unit["omega_z"] == unit["omega_z_std"] == "[dimensionless]"
    c = cells(table_header(units), table_row(msg, None))
    assert float(c["omega_z"]) == pytest.approx(4e-4, rel=1e-6)
    assert float(c["omega_z_std"]) == pytest.approx(2.5e-7, rel=1e-3)


def test_table_keeps_omega1_through_a_zero_rate_and_reheads_on_a_unit_change() -> None:
    """ω1 comes from Ωz/ωz of a gyro's messages; a message at ωz = 0 still shows in rad/s
    (its std × the gyro's ω1); a gyro without ω1 gets its own header."""
    import io

    out = io.StringIO()
    table = RateTable(out, live=False)
    warn = [RateWarning(code="sigma2_large", severity="warning", message="σ2").model_dump()]
    table.add(rate("g1", omega_z=4e-4, std=2.5e-7))
    table.add(rate("g1", omega_z=0.0, std=3e-7, warnings=warn))
    table.add(rate("t1", omega_z=2e-4, std=1e-7, omega1=None))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 + 2 + 2 + 1
    head_rad = "\n".join(lines[0:2])
    assert dict(split_header(head_rad))["omega_z_std"] == "[rad/s]"
    zero = cells(head_rad, lines[3])
    assert float(zero["omega_z"]) == 0.0
    assert float(zero["omega_z_std"]) == pytest.approx(3e-7 * W1, rel=1e-3)
    assert zero["warnings"] == "sigma2_large"
    head_dim = "\n".join(lines[4:6])
    assert dict(split_header(head_dim))["omega_z_std"] == "[dimensionless]"
    assert float(cells(head_dim, lines[6])["omega_z_std"]) == pytest.approx(1e-7, rel=1e-3)


def test_live_table_groups_rows_under_their_units() -> None:
    import io

    out = io.StringIO()
    table = RateTable(out, live=True)
    table.add(rate("g1"))
    table.add(rate("t1", omega1=None))
    frame = out.getvalue().rsplit("\x1b[H\x1b[J", 1)[1].splitlines()
    assert len(frame) == 6  # two headers of two lines, one row under each
    blocks = {frame[1].split()[3]: frame[2], frame[4].split()[3]: frame[5]}
    assert blocks["[rad/s]"].split()[0] == "g1"
    assert blocks["[dimensionless]"].split()[0] == "t1"


def test_format_samples_prints_a_batch_row_by_row() -> None:
    """A ``gyro/<id>/rates`` batch is one object per estimate (its rows, as a rate message
    alone is printed), wrapped with ``--with-key``; a batch that does not validate is one
    error object; any other key is :func:`format_sample`'s one object."""
    rows = [rate("g1", omega_z=4e-4), rate("g1", omega_z=5e-4)]
    body = json.dumps({"schema_version": 1, "gyro_id": "g1", "rates": rows}).encode()
    assert format_samples("gyro/g1/rates", body, None) == rows
    assert format_samples("gyro/g1/rates", body, None, with_key=True) == [
        {"key": "gyro/g1/rates", "value": r} for r in rows]
    alone = json.dumps(rows[0]).encode()
    assert format_samples("gyro/g1/rate", alone, None) == [rows[0]] == [
        format_sample("gyro/g1/rate", alone, None)]
    for bad in (json.dumps({"schema_version": 1, "gyro_id": "g1", "rates": []}).encode(),
                json.dumps({"schema_version": 1, "gyro_id": "g2", "rates": rows}).encode(),
                alone):  # empty; rows of another gyro; a single message on the batch key
        [err] = format_samples("gyro/g1/rates", bad, None)
        assert err["kind"] == "invalid" and err["key"] == "gyro/g1/rates", err
    other = format_samples("gyro/g1/status", b'{"a": 1}', None)
    assert other == [{"a": 1}]


def test_only_rate_keys_fill_the_table() -> None:
    """With ``--table`` an object on another key (``gyro/g1/truth``, never verified as a
    rate) is printed as a line, never shown as the gyro's row, whatever fields it has; a
    single rate message on ``gyro/<id>/rate`` is validated like a batch."""
    out = io.StringIO()
    table = RateTable(out, live=False)
    forged = {"gyro_id": "g1", "omega_z": 0.5}
    _show([forged], table, out, 0, rates=False)
    assert table.rows == {} and json.loads(out.getvalue()) == forged
    [err] = format_samples("gyro/g1/rate", json.dumps(forged).encode(), None)
    assert err["kind"] == "invalid"
    _show([rate("g1")], table, out, 1, rates=True)
    assert list(table.rows) == ["g1"]


def _blocks(lines: list[str]) -> dict[str, tuple[str, list[str]]]:
    """gyro id -> (its two-line header, its rows) of ``sub --table`` output (not a
    terminal: a header whenever the units change, then the rows)."""
    out: dict[str, tuple[str, list[str]]] = {}
    head = ""
    for i, line in enumerate(lines):
        if line.split()[0] == "gyro_id":
            head = "\n".join(lines[i:i + 2])
        elif not line.lstrip().startswith("["):
            out.setdefault(line.split()[0], (head, []))[1].append(line)
    return out


def test_sub_table_command_over_zenoh(zenoh_session: Any, loopback_endpoint: str) -> None:
    """The real ``gyro-ident sub --table`` (its default key expression, gyro/*/rates; not a
    terminal: a header, then one line per estimate) on rate batches published here."""
    pub_session: zenoh.Session = zenoh_session("--listen", loopback_endpoint)
    pubs = {g: pub_session.declare_publisher(f"gyro/{g}/rates") for g in ("g1", "t1")}
    proc = subprocess.Popen([*gyro_ident_command(), "sub", "--table",
                             "--count", "3", "--timeout", "60", "--connect",
                             loopback_endpoint], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: all(has_match(p) for p in pubs.values())
                        or proc.poll() is not None, 60.0), "the subscriber never matched"
        assert proc.poll() is None, proc.communicate()
        g1 = [rate("g1"), rate("g1", omega_z=6e-4, std=3e-7)]
        pubs["g1"].put(RateBatch(gyro_id="g1", rates=g1).model_dump_json())
        pubs["t1"].put(RateBatch(gyro_id="t1", rates=[rate("t1", omega1=None)])
                       .model_dump_json())
        out, err = proc.communicate(timeout=60)
    finally:
        stop_process(proc, 5.0)
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 7, out  # the two gyros' units differ: a header above each block
    blocks = _blocks(lines)
    assert sorted(blocks) == ["g1", "t1"], out
    head, rows = blocks["g1"]
    assert dict(split_header(head))["omega_z"] == "[rad/s]" and len(rows) == 2, out
    for row, (wz, std) in zip(rows, ((4e-4, 2.5e-7), (6e-4, 3e-7)), strict=True):
        assert float(cells(head, row)["omega_z"]) == pytest.approx(wz * W1, rel=1e-5)
        assert float(cells(head, row)["omega_z_std"]) == pytest.approx(std * W1, rel=1e-3)
    head, rows = blocks["t1"]
    assert dict(split_header(head))["omega_z_std"] == "[dimensionless]" and len(rows) == 1
    assert float(cells(head, rows[0])["omega_z_std"]) == pytest.approx(2.5e-7, rel=1e-3)


def test_sub_count_counts_printed_lines(zenoh_session: Any, loopback_endpoint: str) -> None:
    """``gyro-ident sub --count 2`` on one batch of three estimates prints its first two
    rows, one JSON line each, and exits 0 (the count is of lines, not of samples)."""
    pub_session: zenoh.Session = zenoh_session("--listen", loopback_endpoint)
    pub = pub_session.declare_publisher("gyro/g1/rates")
    proc = subprocess.Popen([*gyro_ident_command(), "sub", "--count", "2", "--timeout", "60",
                             "--connect", loopback_endpoint], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: has_match(pub) or proc.poll() is not None, 60.0), \
            "the subscriber never matched"
        assert proc.poll() is None, proc.communicate()
        rows = [rate("g1", omega_z=w) for w in (1e-4, 2e-4, 3e-4)]
        pub.put(RateBatch(gyro_id="g1", rates=rows).model_dump_json())
        out, err = proc.communicate(timeout=60)
    finally:
        stop_process(proc, 5.0)
    assert proc.returncode == 0, err
    assert [json.loads(line) for line in out.splitlines()] == rows[:2], out
