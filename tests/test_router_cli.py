"""``gyro-ident router``: lifecycle as a real subprocess, and its errors (exit 2).

The subprocess runs deploy/router.json5 with ``--listen tcp/127.0.0.1:0``; two Zenoh
clients that know only the router's printed endpoint exchange a sample through it.
Bad configurations are run in-process through ``gyro_ident.cli.main.main`` (they fail
before or while opening, so nothing keeps running).
"""

from __future__ import annotations

import json
import signal
from collections.abc import Callable
from pathlib import Path

import pytest

from gyro_ident.cli.main import main
from tests.router_process import (
    ROOT,
    RouterProcess,
    client_session,
    free_port,
    has_match,
)

pytestmark = pytest.mark.timeout(120)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_router_routes_and_exits_0_on_signal(
        signum: signal.Signals, start_router: Callable[..., RouterProcess],
        poll: Callable[[Callable[[], object], float, str], None]) -> None:
    router = start_router("--config", "deploy/router.json5", "--listen", "tcp/127.0.0.1:0")
    endpoint = router.endpoint("tcp")
    assert endpoint.startswith("tcp/127.0.0.1:")
    assert not endpoint.endswith(":0")  # the actual port, from the admin space
    assert endpoint != "tcp/127.0.0.1:7447"  # --listen replaced the config's endpoint
    a, b = client_session(endpoint), client_session(endpoint)
    try:
        assert [str(z) for z in a.info.routers_zid()] == [router.zid]
        got: list[bytes] = []
        sub = b.declare_subscriber("gyro/g1/rate", lambda s: got.append(
            s.payload.to_bytes()))
        pub = a.declare_publisher("gyro/g1/rate")
        poll(lambda: has_match(pub), 10.0, "the publisher sees the subscriber")
        pub.put(b"through the router")
        poll(lambda: got == [b"through the router"], 10.0, "the sample came through")
        sub.undeclare()
    finally:
        a.close()
        b.close()
    router.proc.send_signal(signum)
    assert router.proc.wait(20.0) == 0
    router.stop()
    assert "gyro-ident router: stopped" in router.stderr


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    code = main(["router", *args])
    return code, capsys.readouterr().err


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "router.json5"
    path.write_text(text)
    return str(path)


def test_missing_config_file_exits_2(capsys: pytest.CaptureFixture[str],
                                     tmp_path: Path) -> None:
    code, err = _run(capsys, "--config", str(tmp_path / "absent.json5"))
    assert code == 2
    assert "no such file" in err and "absent.json5" in err


def test_syntax_error_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = _run(capsys, "--config", _write(tmp_path, '{ mode: "router", listen: '))
    assert code == 2
    assert "invalid Zenoh configuration" in err and "router.json5" in err


def test_unknown_key_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = _run(capsys, "--config", _write(tmp_path, '{ mode: "router", lisen: {} }'))
    assert code == 2
    assert "invalid Zenoh configuration" in err


def test_non_router_mode_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = _run(capsys, "--config", _write(tmp_path, '{ mode: "peer" }'))
    assert code == 2
    assert "sets mode 'peer'" in err
    code, err = _run(capsys, "--config", str(ROOT / "deploy" / "router.json5"), "--mode", "client")
    assert code == 2
    assert "--mode" in err


def test_inconsistent_access_control_exits_2(capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path) -> None:
    # a policy naming an undeclared subject: Zenoh refuses to start (fails closed)
    text = """{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"] },
      scouting: { multicast: { enabled: false } },
      access_control: { enabled: true, default_permission: "deny",
        rules: [{ id: "r", permission: "allow", messages: ["put"], key_exprs: ["a"] }],
        subjects: [{ id: "s", usernames: ["u"] }],
        policies: [{ rules: ["r"], subjects: ["nobody"] }] } }"""
    code, err = _run(capsys, "--config", _write(tmp_path, text))
    assert code == 2
    assert "Access control not enabled" in err and "nobody" in err


def test_missing_password_dictionary_exits_2(capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    text = (ROOT / "deploy" / "router-tls.json5").read_text().replace(
        "deploy/certs/", f"{tmp_path}/no-such-dir/").replace(":7447", ":0")
    code, err = _run(capsys, "--config", _write(tmp_path, text))
    assert code == 2
    assert "cannot open the Zenoh session" in err and "dictionary file" in err


def test_missing_tls_key_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    (tmp_path / "usrpwd.txt").write_text("gyro-sim:pw\n")
    text = (ROOT / "deploy" / "router-tls.json5").read_text().replace(
        "deploy/certs/usrpwd.txt", f"{tmp_path}/usrpwd.txt").replace(
        "deploy/certs/", f"{tmp_path}/no-such-dir/").replace(":7447", ":0")
    code, err = _run(capsys, "--config", _write(tmp_path, text))
    assert code == 2
    assert "TLS listener" in err and "private key" in err


def test_print_config_applies_listen_override(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    code = main(["router", "--config", str(ROOT / "deploy" / "router.json5"),
                 "--listen", endpoint, "--print-config"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["mode"] == "router"
    assert out["listen"]["endpoints"] == [endpoint]
    assert out["scouting"]["multicast"]["enabled"] is False
