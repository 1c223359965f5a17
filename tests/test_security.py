"""Security of the deploy/ configuration, checked against the real router process.

Certificates come from running deploy/make-dev-ca.sh once (session fixture). The router
is ``gyro-ident router --config <deploy/router-tls.json5 with the test's certificate
directory and port 0>`` in a subprocess; every test client is a Zenoh CLIENT built from
deploy/client-<role>.json5 that connects only to that router, so every message crosses
the router, which is where access control is enforced. Loopback only.

Expected outcomes (zenoh 1.10.2):
- a TLS client without the CA, without a client certificate, or with a certificate from
  another CA, and a client with a wrong or no password: ``zenoh.open`` raises ZError
  ("Unable to connect"), no session;
- a put denied by the ACL is dropped by the router: the subscriber never sees it, while
  an authorised put on the same key, sent after it, does arrive.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from gyro_ident.protocol.rates import rates_of
from tests.router_process import (
    DEPLOY,
    RouterProcess,
    deploy_config,
    deploy_text,
    gyro_node_command,
    has_match,
    holds,
    wait_for,
)

#: How long a put that should NOT arrive is given to arrive anyway.
DENIED_GRACE_S = 1.0
#: Bound on anything that should happen (declaration propagation, delivery).
DELIVERY_TIMEOUT_S = 10.0

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Run the real deploy/make-dev-ca.sh once into a temporary directory."""
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(["bash", str(DEPLOY / "make-dev-ca.sh"), str(out)], check=True,
                   capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="session")
def rogue_certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second, unrelated CA with certificates carrying the same common names."""
    out = tmp_path_factory.mktemp("rogue")
    subprocess.run(["bash", str(DEPLOY / "make-dev-ca.sh"), str(out)], check=True,
                   capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="module")
def router(certs: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RouterProcess]:
    """deploy/router-tls.json5 (own certs, port 0) in a real ``gyro-ident router``."""
    cfg = deploy_config("router-tls.json5", certs, tmp_path_factory.mktemp("router"),
                        {'"tls/127.0.0.1:7447"': '"tls/127.0.0.1:0"'})
    proc = RouterProcess("--config", str(cfg)).wait_ready()
    yield proc
    proc.stop()


def client_config(role: str, certs: Path, endpoint: str, **overrides: object) -> zenoh.Config:
    """deploy/client-<role>.json5 with the test's certificates and router endpoint.

    ``overrides`` maps Zenoh config paths (``/`` written as ``__``) to JSON values.
    """
    conf = zenoh.Config.from_json5(deploy_text(f"client-{role}.json5", certs))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for key, value in overrides.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return conf


def as_identity(certs: Path, name: str) -> dict[str, object]:
    """Overrides that make the sim client config present identity ``gyro-<name>``."""
    return {
        "transport__link__tls__connect_private_key": f"{certs}/{name}.key",
        "transport__link__tls__connect_certificate": f"{certs}/{name}.pem",
        "transport__auth__usrpwd__user": f"gyro-{name}",
        "transport__auth__usrpwd__password": f"dev-{name}-password",
    }


@pytest.fixture(scope="module")
def clients(router: RouterProcess, certs: Path) -> Iterator[dict[str, zenoh.Session]]:
    """One authenticated client session per identity, all through the router."""
    ep = router.endpoint("tls")
    sessions = {role: zenoh.open(client_config(role, certs, ep))
                for role in ("sim", "estimator", "recorder")}
    sessions["intruder"] = zenoh.open(client_config("sim", certs, ep,
                                                    **as_identity(certs, "intruder")))
    # certificate of the simulator, password of the estimator: matches no subject
    sessions["mixed"] = zenoh.open(client_config(
        "sim", certs, ep, transport__auth__usrpwd__user="gyro-estimator",
        transport__auth__usrpwd__password="dev-estimator-password"))
    for name, s in sessions.items():
        assert [str(z) for z in s.info.routers_zid()] == [router.zid], name
    yield sessions
    for s in sessions.values():
        s.close()


class Inbox:
    """A subscriber collecting payloads."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.got: list[bytes] = []
        self.sub = session.declare_subscriber(key, lambda s: self.got.append(
            s.payload.to_bytes()))

    def wait(self, payload: bytes, timeout_s: float = DELIVERY_TIMEOUT_S) -> bool:
        return wait_for(lambda: payload in self.got, timeout_s)

    def close(self) -> None:
        self.sub.undeclare()


def matched_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A declared publisher, once it sees the (remote) subscriber through the router."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: has_match(pub), DELIVERY_TIMEOUT_S), key
    return pub


# --- authentication: refused sessions ---------------------------------------------------

def _refused(conf: zenoh.Config) -> str:
    with pytest.raises(zenoh.ZError) as err:
        zenoh.open(conf)
    return str(err.value)


def test_client_without_the_ca_is_refused(router: RouterProcess, certs: Path) -> None:
    # no root CA: the router's certificate (from the dev CA) cannot be verified
    msg = _refused(client_config("sim", certs, router.endpoint("tls"),
                                 transport__link__tls__root_ca_certificate=None))
    assert "Unable to connect" in msg


def test_client_without_a_certificate_is_refused(router: RouterProcess, certs: Path) -> None:
    # mutual TLS: trusts the router but presents no certificate of its own
    msg = _refused(client_config("sim", certs, router.endpoint("tls"),
                                 transport__link__tls__enable_mtls=False,
                                 transport__link__tls__connect_private_key=None,
                                 transport__link__tls__connect_certificate=None))
    assert "Unable to connect" in msg


def test_certificate_from_another_ca_is_refused(router: RouterProcess, certs: Path,
                                                rogue_certs: Path) -> None:
    # CN "gyro-sim" and the right password, but signed by an unrelated CA
    msg = _refused(client_config(
        "sim", certs, router.endpoint("tls"),
        transport__link__tls__connect_private_key=f"{rogue_certs}/sim.key",
        transport__link__tls__connect_certificate=f"{rogue_certs}/sim.pem"))
    assert "Unable to connect" in msg


@pytest.mark.parametrize("password", ["wrong-password", None])
def test_wrong_or_missing_password_is_refused(router: RouterProcess, certs: Path,
                                              password: str | None) -> None:
    msg = _refused(client_config("sim", certs, router.endpoint("tls"),
                                 transport__auth__usrpwd__password=password))
    assert "Unable to connect" in msg


def test_plain_tcp_is_not_accepted(router: RouterProcess, certs: Path) -> None:
    tcp = router.endpoint("tls").replace("tls/", "tcp/", 1)
    assert "Unable to connect" in _refused(client_config("sim", certs, tcp))


# --- access control ---------------------------------------------------------------------

def test_simulator_signals_reach_an_estimator(clients: dict[str, zenoh.Session]) -> None:
    inbox = Inbox(clients["estimator"], "gyro/*/signals")
    try:
        pub = matched_publisher(clients["sim"], "gyro/g1/signals")
        pub.put(b"chunk-1")
        assert inbox.wait(b"chunk-1")
        pub.undeclare()
    finally:
        inbox.close()


def only_genuine_arrives(inbox: Inbox, forged: list[tuple[zenoh.Session, bytes]],
                         genuine: zenoh.Publisher) -> None:
    """Send the forged puts, then the genuine one; once it arrived, the inbox must hold
    the genuine put only for :data:`DENIED_GRACE_S` more (fails at a forged arrival)."""
    key = str(inbox.sub.key_expr)
    for session, payload in forged:
        session.put(key, payload)  # session.put is sent whatever the client knows
    genuine.put(b"genuine")
    assert inbox.wait(b"genuine")
    assert holds(lambda: inbox.got == [b"genuine"], DENIED_GRACE_S), inbox.got


@pytest.mark.parametrize("key", ["gyro/g1/rates", "gyro/g1/rate"])
def test_unauthorised_rate_puts_never_reach_a_subscriber(
        clients: dict[str, zenoh.Session], key: str) -> None:
    """Both rate outputs (the batches and, with --per-estimate-rate, the single
    estimates) are the estimator identity's alone."""
    inbox = Inbox(clients["recorder"], key)
    try:
        # the simulator's declared publisher DOES see the subscriber (declarations may
        # reach it), so its put is really sent: the router has to drop it
        matched_publisher(clients["sim"], key).put(b"forged-by-sim-publisher")
        only_genuine_arrives(
            inbox,
            [(clients["sim"], b"forged-by-sim"), (clients["intruder"], b"forged-by-intruder"),
             (clients["mixed"], b"forged-by-mixed-identity")],
            matched_publisher(clients["estimator"], key))
    finally:
        inbox.close()


def test_unauthorised_signals_are_dropped(clients: dict[str, zenoh.Session]) -> None:
    inbox = Inbox(clients["recorder"], "gyro/g2/signals")
    try:
        only_genuine_arrives(
            inbox,
            [(clients["estimator"], b"forged-by-estimator"),
             (clients["intruder"], b"forged-by-intruder"),
             (clients["mixed"], b"forged-by-mixed-identity")],
            matched_publisher(clients["sim"], "gyro/g2/signals"))
    finally:
        inbox.close()


def test_only_authorised_identities_receive_signals(clients: dict[str, zenoh.Session]) -> None:
    allowed = {r: Inbox(clients[r], "gyro/g4/signals") for r in ("estimator", "recorder")}
    recorder_all = Inbox(clients["recorder"], "gyro/**")
    spy = Inbox(clients["intruder"], "gyro/g4/signals")
    try:
        pub = matched_publisher(clients["sim"], "gyro/g4/signals")
        pub.put(b"chunk")
        for role, inbox in allowed.items():
            assert inbox.wait(b"chunk"), role
        assert recorder_all.wait(b"chunk")
        assert holds(lambda: spy.got == [], DENIED_GRACE_S), spy.got
    finally:
        for inbox in (*allowed.values(), recorder_all, spy):
            inbox.close()


def test_params_queryable_answers_estimator_not_intruder(
        clients: dict[str, zenoh.Session]) -> None:
    answer = b'{"schema": "params"}'
    queryable = clients["sim"].declare_queryable(
        "gyro/g5/params", lambda q: q.reply("gyro/g5/params", answer))
    try:
        def replies(role: str) -> list[bytes]:
            return [r.ok.payload.to_bytes()
                    for r in clients[role].get("gyro/g5/params", timeout=2.0)
                    if r.ok is not None]
        got: list[bytes] = []

        def answered() -> bool:
            got[:] = replies("estimator")
            return bool(got)
        assert wait_for(answered, DELIVERY_TIMEOUT_S, 0.2)
        assert got == [answer]
        assert replies("intruder") == []
    finally:
        queryable.undeclare()


def test_liveliness_seen_by_estimator_not_by_intruder(
        clients: dict[str, zenoh.Session]) -> None:
    token = clients["sim"].liveliness().declare_token("gyro/g6/alive")
    try:
        def alive(role: str) -> list[str]:
            return [str(r.ok.key_expr)
                    for r in clients[role].liveliness().get("gyro/*/alive", timeout=2.0)
                    if r.ok is not None]
        assert wait_for(lambda: "gyro/g6/alive" in alive("estimator"),
                        DELIVERY_TIMEOUT_S, 0.2)
        assert alive("intruder") == []
    finally:
        token.undeclare()


# --- the other subject kinds (zenoh feature checks; router in this process) -------------

def _variant_router(kind: str, certs: Path) -> tuple[zenoh.Session, str]:
    """router-tls.json5 with the subjects matched by ``kind`` alone; port 0."""
    conf = zenoh.Config.from_json5(deploy_text("router-tls.json5", certs))
    roles = {"simulators": "sim", "estimators": "estimator", "recorders": "recorder"}
    if kind == "usernames":  # plain TCP, no TLS at all: identity = user name
        conf.insert_json5("transport/link/protocols", '["tcp"]')
        conf.insert_json5("transport/link/tls", "{}")
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        subjects = [{"id": s, "usernames": [f"gyro-{r}"]} for s, r in roles.items()]
    elif kind == "cert_common_names":  # mutual TLS, no passwords: identity = CN
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", "null")
        conf.insert_json5("listen/endpoints", '["tls/127.0.0.1:0"]')
        subjects = [{"id": s, "cert_common_names": [f"gyro-{r}"]} for s, r in roles.items()]
    else:  # interfaces AND user names; the simulators only on an interface that is not lo
        conf.insert_json5("listen/endpoints", '["tls/127.0.0.1:0"]')
        subjects = [{"id": s, "usernames": [f"gyro-{r}"],
                     "interfaces": ["lo" if r != "sim" else "gyro-none0"]}
                    for s, r in roles.items()]
    conf.insert_json5("access_control/subjects", json.dumps(subjects))
    router = zenoh.open(conf)
    locator = next(
        json.loads(r.ok.payload.to_bytes())["locators"][0]
        for r in router.get(f"@/{router.info.zid()}/router", timeout=5.0) if r.ok is not None)
    return router, locator


@pytest.mark.parametrize("kind", ["usernames", "cert_common_names", "interfaces"])
def test_acl_subjects_by_each_kind(kind: str, certs: Path) -> None:
    router, endpoint = _variant_router(kind, certs)
    no_password = ({"transport__auth__usrpwd__user": None,
                    "transport__auth__usrpwd__password": None}
                   if kind == "cert_common_names" else {})
    sessions = {r: zenoh.open(client_config(r, certs, endpoint, **no_password))
                for r in ("sim", "estimator", "recorder")}
    signals = Inbox(sessions["estimator"], "gyro/g1/signals")
    rate = Inbox(sessions["recorder"], "gyro/g1/rates")
    try:
        only_genuine_arrives(rate, [(sessions["sim"], b"forged-by-sim")],
                             matched_publisher(sessions["estimator"], "gyro/g1/rates"))
        if kind == "interfaces":  # the simulators' subject requires another interface
            def refused() -> bool:  # declarations have propagated (above); put for 1 s
                sessions["sim"].put("gyro/g1/signals", b"sim-signals")
                return signals.got == []
            assert holds(refused, 1.0, 0.1), signals.got
        else:
            matched_publisher(sessions["sim"], "gyro/g1/signals").put(b"sim-signals")
            assert signals.wait(b"sim-signals")
    finally:
        for inbox in (signals, rate):
            inbox.close()
        for s in sessions.values():
            s.close()
        router.close()


# --- the real nodes with the deploy files ----------------------------------------------

def test_real_nodes_through_the_secured_router(router: RouterProcess, certs: Path,
                                               clients: dict[str, zenoh.Session],
                                               tmp_path: Path) -> None:
    """gyro-estimator and gyro-sim as subprocesses with deploy/client-*.json5: the
    estimator gets the signals and the parameters (queried from the simulator) through
    the router, and its rate batches reach the recorder identity. Real-time pacing: a
    simulator publishing as fast as possible can starve its own params queryable for
    longer than the estimator's 2 s query timeout on a loaded machine."""
    ep = router.endpoint("tls")
    rates = Inbox(clients["recorder"], "gyro/g7/rates")
    est_cfg = deploy_config("client-estimator.json5", certs, tmp_path)
    sim_cfg = deploy_config("client-sim.json5", certs, tmp_path)
    common = ["--mode", "client", "--connect", ep]
    estimator = subprocess.Popen(
        [*gyro_node_command("gyro-estimator"), *common, "--zenoh-config", str(est_cfg),
         "--gyro-id", "g7"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        sim = subprocess.run(
            [*gyro_node_command("gyro-sim"), *common, "--zenoh-config", str(sim_cfg),
             "--params", "SET5", "--gyro-id", "g7", "--omega1", "1000", "--duration", "4s",
             "--realtime", "--wait-subscriber", "30"],
            capture_output=True, text=True, timeout=90)
        assert sim.returncode == 0, sim.stderr
        got_rate = wait_for(lambda: bool(rates.got), 30.0)
    finally:
        rates.close()
        estimator.terminate()
        _, err = estimator.communicate(timeout=30)
    assert got_rate, f"no rate message; estimator: {err}; sim: {sim.stderr}"
    rows = rates_of("gyro/g7/rates", rates.got[0])
    assert rows and all(r.gyro_id == "g7" for r in rows)
    assert estimator.returncode == 0, err


# --- per-gyro authorisation (deploy/router-tls-per-gyro.json5) ---------------------------

@pytest.fixture(scope="module")
def per_gyro(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, zenoh.Session]]:
    """The per-gyro router with identities sim-g1, sim-g2, estimator, recorder."""
    certs = tmp_path_factory.mktemp("certs-per-gyro")
    subprocess.run(["bash", str(DEPLOY / "make-dev-ca.sh"), str(certs)], check=True,
                   capture_output=True, timeout=60,
                   env={**os.environ, "EXTRA_IDS": "sim-g1 sim-g2"})
    cfg = deploy_config("router-tls-per-gyro.json5", certs, tmp_path_factory.mktemp("r"),
                        {'"tls/127.0.0.1:7447"': '"tls/127.0.0.1:0"'})
    router = RouterProcess("--config", str(cfg)).wait_ready()
    ep = router.endpoint("tls")
    sessions = {name: zenoh.open(client_config("sim", certs, ep, **as_identity(certs, name)))
                for name in ("sim-g1", "sim-g2")}
    sessions.update({role: zenoh.open(client_config(role, certs, ep))
                     for role in ("estimator", "recorder")})
    yield sessions
    for s in sessions.values():
        s.close()
    router.stop()


def test_per_gyro_acl_each_simulator_only_its_own_gyro(
        per_gyro: dict[str, zenoh.Session]) -> None:
    inbox = Inbox(per_gyro["recorder"], "gyro/g2/signals")
    try:
        only_genuine_arrives(
            inbox, [(per_gyro["sim-g1"], b"forged-by-sim-g1"),
                    (per_gyro["estimator"], b"forged-by-estimator")],
            matched_publisher(per_gyro["sim-g2"], "gyro/g2/signals"))
    finally:
        inbox.close()
    mine = Inbox(per_gyro["estimator"], "gyro/g1/signals")
    try:
        only_genuine_arrives(mine, [(per_gyro["sim-g2"], b"forged-by-sim-g2")],
                             matched_publisher(per_gyro["sim-g1"], "gyro/g1/signals"))
    finally:
        mine.close()


def test_per_gyro_acl_params_only_from_the_owner(per_gyro: dict[str, zenoh.Session]) -> None:
    rogue = per_gyro["sim-g1"].declare_queryable(
        "gyro/g2/params", lambda q: q.reply("gyro/g2/params", b"rogue"))
    real = per_gyro["sim-g2"].declare_queryable(
        "gyro/g2/params", lambda q: q.reply("gyro/g2/params", b"real"))
    try:
        def replies() -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in
                    per_gyro["estimator"].get("gyro/g2/params", timeout=2.0)
                    if r.ok is not None]

        assert wait_for(lambda: replies() == [b"real"], DELIVERY_TIMEOUT_S)
        # the rogue queryable is never reached, query after query
        assert holds(lambda: replies() == [b"real"], DENIED_GRACE_S)
    finally:
        rogue.undeclare()
        real.undeclare()


def test_per_gyro_acl_estimators_publish_only_rate_and_status(
        per_gyro: dict[str, zenoh.Session]) -> None:
    inbox = Inbox(per_gyro["recorder"], "gyro/g1/truth")
    try:
        only_genuine_arrives(inbox, [(per_gyro["estimator"], b"forged-truth")],
                             matched_publisher(per_gyro["sim-g1"], "gyro/g1/truth"))
    finally:
        inbox.close()
    for key in ("gyro/g1/rates", "gyro/g1/rate"):
        rate = Inbox(per_gyro["recorder"], key)
        try:
            only_genuine_arrives(rate, [(per_gyro["sim-g1"], b"forged-rate")],
                                 matched_publisher(per_gyro["estimator"], key))
        finally:
            rate.close()
