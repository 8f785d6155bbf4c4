"""Securing the link (docs/SERVICE.md "Securing the link"): TLS, mutual TLS and access control.

Every Zenoh configuration here is one of the example files of docs/zenoh/, loaded as it is; the tests
change only the endpoints (a free port on 127.0.0.1) and, for the other clients of the mTLS examples,
which certificate is presented. The certificates are made with the openssl commands of the docs into
``tmp_path/tls``, and the tests run in ``tmp_path`` so that the files' relative ``tls/...`` paths hold.
The router is a router-mode session of this process; the service (and sonar-replay) are real processes.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from sonar_proposals.protocol import (
    FanGeometry,
    FramePublisher,
    ProposalSet,
    ProposalSubscriber,
    Status,
    StatusSubscriber,
    frame_key,
)

DAEMON = "sonar_proposals.runtime.service"  # the service's module (python -m DAEMON)
REPLAY = "sonar_proposals.runtime.replay"
DOCS = Path(__file__).resolve().parents[3] / "docs" / "zenoh"
SERVICE = "svc-secure"
SIZE = (192, 240)  # width, height: small frames, so the engine is quick
CERT_KEYS = (("certificate", "pem"), ("private_key", "key"))  # connect_certificate, connect_private_key
CLIENTS = ("proposald", "sonar-driver", "viewer")  # common names of the client certificates

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(60)]


def make_certs(folder: Path) -> None:
    """The openssl commands of the docs: a CA, the router's certificate (localhost, 127.0.0.1), clients'."""
    folder.mkdir()

    def openssl(*args: str) -> None:
        run = subprocess.run(["openssl", *args], cwd=folder, capture_output=True, text=True, timeout=30)
        assert run.returncode == 0, f"openssl {' '.join(args)}: {run.stderr}"

    key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl(
        "req",
        "-x509",
        *key,
        "-days",
        "3650",
        "-subj",
        "/CN=sonar-proposals CA",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
    )
    (folder / "router.ext").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n"
    )
    (folder / "client.ext").write_text("extendedKeyUsage=clientAuth\n")
    for name, ext in [("router", "router.ext")] + [(cn, "client.ext") for cn in CLIENTS]:
        openssl("req", *key, "-subj", f"/CN={name}", "-keyout", f"{name}.key", "-out", f"{name}.csr")
        sign = ["-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-days", "825", "-extfile", ext]
        openssl("x509", "-req", "-in", f"{name}.csr", *sign, "-out", f"{name}.pem")


@pytest.fixture
def certs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """tmp_path/tls with the certificates; the test (and the processes it starts) run in tmp_path."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command-line tool is not installed")
    make_certs(tmp_path / "tls")
    monkeypatch.chdir(tmp_path)
    return tmp_path / "tls"


def endpoint(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


def example(name: str, port: int, cert: str | None = None, **tls: object):
    """docs/zenoh/NAME as a zenoh.Config, its endpoints moved to 127.0.0.1:PORT; ``cert``: present
    tls/CERT.pem (and .key) instead of the file's client certificate; ``tls``: other tls keys to set."""
    import zenoh

    conf = zenoh.Config.from_file(str(DOCS / name))
    router = json.loads(conf.get_json("mode")) == "router"
    conf.insert_json5("listen/endpoints" if router else "connect/endpoints", json.dumps([endpoint(port)]))
    if cert is not None:
        tls.update({f"connect_{k}": f"tls/{cert}.{ext}" for k, ext in CERT_KEYS})
    for key, value in tls.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return conf


@pytest.fixture
def zopen() -> Iterator:
    """Opens Zenoh sessions in this process (``zopen(conf)``); closes them at teardown, last first."""
    import zenoh

    opened = []

    def open_(conf):
        opened.append(zenoh.open(conf))
        return opened[-1]

    yield open_
    for s in reversed(opened):
        s.close()


class Watch:
    """The service's Status messages and every ProposalSet, as received by one session."""

    def __init__(self, session, spawn):
        self.spawn, self.statuses, self.psets = spawn, [], []
        self._subs = [
            StatusSubscriber(session, SERVICE, callback=self.statuses.append),
            ProposalSubscriber(session, callback=self.psets.append),
        ]

    def answers(self, sonar: str) -> dict[int, ProposalSet]:
        return {p.seq: p for p in list(self.psets) if p.sonar_id == sonar}

    def answer(self, sonar: str, seq: int) -> ProposalSet:
        return self.spawn.wait_for(
            lambda: self.answers(sonar).get(seq), 30, f"the ProposalSet of {sonar}#{seq}"
        )

    def later_status(self, n: int = 5) -> Status:
        """The n-th Status from now (at --status-period 0.2: about n/5 s later)."""
        start = len(self.statuses)
        return self.spawn.wait_for(lambda: self.statuses[start + n - 1 :], 10, f"{n} more Statuses")[0]


def start_service(spawn, watch: Watch, config: str, port: int):
    """sonar-proposald -c docs/zenoh/CONFIG -e tls/127.0.0.1:PORT ..., once its first Status is received."""
    args = ["-c", str(DOCS / config), "-e", endpoint(port), "--no-multicast-scouting"]
    args += ["--service-id", SERVICE, "--status-period", "0.2"]
    daemon = spawn.python(DAEMON, *args, name="daemon")
    spawn.wait_for(lambda: watch.statuses or not daemon.alive(), 45, "the service's first Status")
    assert daemon.alive(), daemon.err()
    return daemon


def send(session, sonar: str, seqs: list[int]) -> None:
    """Publish synthetic frames of ``sonar`` with FramePublisher, once the service's subscription is known."""
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    probe = session.declare_publisher(frame_key(sonar))
    deadline = time.monotonic() + 10
    while not probe.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    assert probe.matching_status.matching, f"no subscriber matches {frame_key(sonar)}"
    probe.undeclare()
    with FramePublisher(session, sonar) as pub:
        for seq in seqs:
            sf = synth_frame(seq, synth_config(*SIZE))
            pub.publish(sf.image, seq=seq, geometry=FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel))
            time.sleep(0.05)


def test_tls_service_answers_and_client_without_ca_is_refused(certs, svc_spawn, zopen):
    import zenoh

    port = svc_spawn.free_port()
    zopen(example("router-tls.json5", port))
    client = zopen(example("service-tls.json5", port))
    watch = Watch(client, svc_spawn)
    start_service(svc_spawn, watch, "service-tls.json5", port)
    send(client, "fls1", [0])
    p = watch.answer("fls1", 0)
    assert 0 < len(p.scores) <= 100 and p.model_id == watch.statuses[-1].model_id != ""
    # Without the CA (Zenoh then trusts only the public web roots), or without TLS: no session.
    no_ca = example("service-tls.json5", port, root_ca_certificate=None)
    plain = zenoh.Config.from_file(str(DOCS / "service-tls.json5"))
    plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    plain.insert_json5("transport/link/protocols", '["tcp"]')
    for conf in (no_ca, plain):
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zopen(conf)
    assert watch.later_status().frames_in == 1


def test_mtls_client_without_certificate_is_refused(certs, svc_spawn, zopen):
    import zenoh

    port = svc_spawn.free_port()
    zopen(example("router-mtls.json5", port))
    viewer = zopen(example("service-mtls.json5", port, cert="viewer"))
    watch = Watch(viewer, svc_spawn)
    start_service(svc_spawn, watch, "service-mtls.json5", port)
    # The CA alone (service-tls.json5, which works with router-tls.json5) is not enough here.
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zopen(example("service-tls.json5", port))
    # sonar-replay with the sonar driver's certificate, as in the docs, is served.
    driver_cert = [f'transport/link/tls/connect_{k}:"tls/sonar-driver.{e}"' for k, e in CERT_KEYS]
    args = f"--synthetic 3 --size {SIZE[0]}x{SIZE[1]} --rate 5 --sonar fls1 -e {endpoint(port)}".split()
    args += ["-c", str(DOCS / "service-mtls.json5"), "--cfg", driver_cert[0], "--cfg", driver_cert[1]]
    replay = svc_spawn.python(REPLAY, *args, "--wait-subscriber", "20", "-q", name="replay")
    assert replay.wait(40) == 0, replay.err()
    assert "published 3 frames" in replay.out()
    assert watch.answer("fls1", 2).sonar_id == "fls1"  # the last frame is always answered


def test_acl_denies_frames_of_viewer_certificate(certs, svc_spawn, zopen):
    port = svc_spawn.free_port()
    zopen(example("router-acl-deny-frames.json5", port))
    viewer = zopen(example("service-mtls.json5", port, cert="viewer"))
    watch = Watch(viewer, svc_spawn)
    start_service(svc_spawn, watch, "service-mtls.json5", port)
    send(viewer, "fls1", [0, 1, 2])
    st = watch.later_status()  # about a second later: the viewer still receives Status, allowed
    assert st.frames_in == 0 and all(s.frames_in == 0 for s in watch.statuses) and not watch.psets
    driver = zopen(example("service-mtls.json5", port, cert="sonar-driver"))
    send(driver, "fls1", [3])
    assert watch.answer("fls1", 3).sonar_id == "fls1"  # the viewer may still watch the proposals
    st = watch.later_status()
    assert (st.frames_in, st.processed, st.rejected) == (1, 1, 0) and set(watch.answers("fls1")) == {3}


def test_allow_list_serves_one_sonar_only(certs, svc_spawn, zopen):
    port = svc_spawn.free_port()
    zopen(example("router-acl-allow-sonar.json5", port))
    client = zopen(example("service-tls.json5", port))
    watch = Watch(client, svc_spawn)
    start_service(svc_spawn, watch, "service-tls.json5", port)  # no --sonar: it subscribes to sonar/*/frame
    send(client, "b", [0, 1])
    send(client, "a", [0])  # after b's frames, on the same link: they would have arrived first
    assert watch.answer("a", 0).sonar_id == "a"
    st = watch.later_status()
    assert (st.frames_in, st.processed, st.rejected) == (1, 1, 0) and not watch.answers("b")
