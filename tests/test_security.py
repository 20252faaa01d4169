"""A secure robot link (`bridge.security`, `ductbot keys`, `--secure DIR`): real certificates,
real TLS sessions, a real `ductbot robot --sim --secure` process. Zenoh drops what access
control refuses without a word, so what the robot received is read from its own counters."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest

from bridge.security import ROLE_CN, SecureSpec, make_keys
from bridge.wire import Wire, encode_command, encode_control
from bridge.zenoh_session import ZenohConfigError, make_config, open_session
from tests.ductbot_cli import REPO, ductbot_command, scenario_with_duration

pytestmark = pytest.mark.zenoh


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    directory = tmp_path_factory.mktemp("keys")
    done = subprocess.run([*ductbot_command(), "keys", str(directory), "--add", "viewer"],
                          capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return directory


def test_keys_makes_a_ca_and_certificates_signed_by_it(keys):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    ca = x509.load_pem_x509_certificate((keys / "ca.pem").read_bytes())
    for name, cn in [*ROLE_CN.items(), ("viewer", "viewer")]:
        cert = x509.load_pem_x509_certificate((keys / f"{name}.pem").read_bytes())
        common_name = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert common_name == cn
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                               ec.ECDSA(cert.signature_hash_algorithm))  # fmt: skip
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in names.get_values_for_type(x509.DNSName)
        assert (keys / f"{name}.key").stat().st_mode & 0o077 == 0  # private keys: owner only
    # a second run with the CA there issues the new certificate from the same CA
    before = (keys / "ca.pem").read_bytes()
    written = make_keys(keys, add=["second_viewer"])
    assert (keys / "ca.pem").read_bytes() == before
    assert [p.name for p in written] == ["second_viewer.pem", "second_viewer.key"]


@pytest.mark.parametrize(
    "args, field",
    [(["--host", "bad host!"], "--host"), (["--add", "ductbot-console"], "--add")],
)
def test_keys_refuses_bad_names(tmp_path, args, field):
    done = subprocess.run([*ductbot_command(), "keys", str(tmp_path / "k"), *args],
                          capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert done.returncode == 2 and field in done.stderr and "Traceback" not in done.stderr


def test_secure_wants_tls_endpoints_and_its_files(keys, tmp_path):
    with pytest.raises(ZenohConfigError, match=r"--listen tcp/127\.0\.0\.1:7448.*tls/"):
        make_config(listen=["tcp/127.0.0.1:7448"], secure=SecureSpec(str(keys), "robot", "robot"))
    with pytest.raises(ZenohConfigError, match=r"no ca\.pem .*ductbot keys"):
        make_config(listen=["tls/127.0.0.1:7448"], secure=SecureSpec(str(tmp_path), "robot",
                                                                     "robot"))  # fmt: skip
    done = subprocess.run([*ductbot_command(), "robot", "--sim", "--secure", str(keys), "--listen",
                           "tcp/127.0.0.1:7448", "--duration", "1"],
                          capture_output=True, text=True, cwd=REPO, timeout=60)  # fmt: skip
    assert done.returncode == 2 and "tls/" in done.stderr and "Traceback" not in done.stderr


def _session(keys, certificate, acting_as, endpoint, mode="peer"):
    config = make_config(connect=[endpoint], listen=[],
                         secure=SecureSpec(str(keys), certificate, acting_as))  # fmt: skip
    config.insert_json5("mode", json.dumps(mode))
    return open_session(config)


def _robot_figures(session) -> dict:
    latest = {}
    subscriber = session.declare_subscriber(
        Wire().telemetry(), lambda s: latest.update(json.loads(s.payload.to_bytes()))
    )
    deadline = time.monotonic() + 5
    while not latest and time.monotonic() < deadline:
        time.sleep(0.05)
    subscriber.undeclare()
    assert latest, "no link figures from the robot"
    return latest


def test_only_the_console_certificate_drives_the_secured_robot(keys, robot_process):
    """Without a certificate signed by the CA a peer sees no robot (peer mode) or cannot open
    (client mode); with a valid certificate in no role it sees nothing and what it puts never
    reaches the robot (its counters); the console's certificate drives it."""
    from app.loop.onboard_protocol import loop_keys

    robot = robot_process("--secure", str(keys), scheme="tls", duration_s=120)
    assert "secure" in robot.banner
    wire = Wire()
    # no certificate: peer mode opens with no peers; client mode does not open
    plain = open_session(make_config(connect=[robot.endpoint], listen=[]))
    try:
        time.sleep(1.0)
        assert list(plain.info.peers_zid()) == []
    finally:
        plain.close()
    client = make_config(connect=[robot.endpoint], listen=[])
    client.insert_json5("mode", json.dumps("client"))
    with pytest.raises(ZenohConfigError):
        open_session(client)
    console = _session(keys, "console", "console", robot.endpoint)
    viewer = _session(keys, "viewer", "console", robot.endpoint)
    try:
        before = _robot_figures(console)
        states = []
        viewer.declare_subscriber(wire.joint_states(), lambda s: states.append(1))
        command_key, _ = loop_keys(wire)
        for seq in range(1, 21):  # what a console does: torque, e-stop, loop commands
            viewer.put(wire.commands(), encode_command(np.full(5, 3.0), seq, 0, 10**9))
            viewer.put(wire.control(), encode_control("estop", seq, 0))
            viewer.put(command_key, json.dumps({"sender": "v", "seq": seq, "status_seq": 0,
                                                "op": "heartbeat", "args": None}))  # fmt: skip
            time.sleep(0.02)
        time.sleep(1.2)  # the link figures go out at 10 Hz
        after = _robot_figures(console)
        for counter in ("commands_received", "controls_received", "malformed"):
            assert after.get(counter, 0) == before.get(counter, 0), (counter, before, after)
        assert after["states_published"] > before["states_published"]  # it runs, it publishes
        assert states == []  # and the viewer hears none of it
        assert not any("v" in p for p in after["peers_alive"] if p.startswith("controller-v"))
        # the console's certificate drives it: e-stop heard
        console.put(wire.control(), encode_control("estop", 1, 0))
        time.sleep(1.2)
        assert _robot_figures(console)["controls_received"] == after["controls_received"] + 1
    finally:
        viewer.close()
        console.close()


def test_a_secured_console_runs_the_paper_scenario_on_the_secured_robot(keys, robot_process,
                                                                        tmp_path):  # fmt: skip
    """`ductbot headless --robot zenoh --secure DIR` against `robot --sim --secure DIR`: the
    loop on the robot tracks as it does on a plain link."""
    robot = robot_process("--secure", str(keys), scheme="tls", duration_s=120)
    out = tmp_path / "run"
    scenario = scenario_with_duration("paper", tmp_path, 8.0)  # 3 s after the 5 s transient
    done = subprocess.run(
        [*ductbot_command(), "headless", "--robot", "zenoh", "--secure", str(keys), "--connect",
         robot.endpoint, "--scenario", scenario, "--out", str(out), "--quiet", "--no-overlay"],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert max(metrics["rms_error_after_transient"]) < 0.01, metrics  # as on a plain link
