"""mTLS + access control from deploy/tls: the cloud's certificate may send goals; nobody else may."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
from progvlm.common import keys, streams
from progvlm.common import messages as m
from progvlm.common.bus import Bus
from progvlm.common.errors import QueryTimeoutError, TransportError
from progvlm.common.settings import SessionSettings

REPO = Path(__file__).resolve().parents[2]
TLS = REPO / "deploy" / "tls"
K = keys.RobotKeys("fr3")

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make test certificates")


def _render(template: str, certs: Path, port: int, out: Path) -> Path:
    text = (TLS / template).read_text().replace("CERTS", str(certs)).replace("ROUTER_HOST", "127.0.0.1")
    text = text.replace("0.0.0.0:7448", f"127.0.0.1:{port}").replace("127.0.0.1:7448", f"127.0.0.1:{port}")
    out.write_text(text)
    return out


def edge_server(config: str, seconds: float) -> None:
    with Bus(SessionSettings(config_file=Path(config))) as bus:
        bus.declare_token(streams.EDGE_ALIVE, K)
        bus.queryable(streams.GOAL, K, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True))
        time.sleep(seconds)  # deliberate: the server process's lifetime; the test ends it sooner


def _goal() -> m.ActionGoal:
    return m.ActionGoal(goal_id="g-1", scene_seq=1, calls=[m.ActionCall(name="observe")])


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(["bash", str(TLS / "make-certs.sh"), str(out)], check=True, capture_output=True, timeout=60)
    return out


def test_authorised_cloud_reaches_goal_queryable_and_others_are_refused(certs, tmp_path, port, spawn, run_cli):
    router_cfg = _render("router-mtls.json5", certs, port, tmp_path / "router.json5")
    edge_cfg = _render("edge-mtls.json5", certs, port, tmp_path / "edge.json5")
    cloud_cfg = _render("cloud-mtls.json5", certs, port, tmp_path / "cloud.json5")
    router = run_cli("router", "--config", str(router_cfg), "--duration", "40")
    assert router.stdout is not None and "listening" in router.stdout.readline()
    spawn(edge_server, str(edge_cfg), 40.0)

    with Bus(SessionSettings(config_file=cloud_cfg)) as cloud:
        assert cloud.wait_alive(streams.EDGE_ALIVE, K, timeout_s=15.0), "cloud never saw the edge through the mTLS router"
        reply = cloud.query(streams.GOAL, K, _goal(), timeout_s=3.0)
        assert reply.accepted and reply.goal_id == "g-1"

    # The edge's own certificate is authenticated but not authorised to send goals.
    with Bus(SessionSettings(config_file=edge_cfg)) as imposter:
        assert imposter.wait_alive(streams.EDGE_ALIVE, K, timeout_s=10.0)  # connected and routed, yet:
        with pytest.raises(QueryTimeoutError):
            imposter.query(streams.GOAL, K, _goal(), timeout_s=1.5)

    # A look-alike "cloud" certificate from another CA fails the TLS handshake.
    rogue_cfg = tmp_path / "rogue.json5"
    rogue_cfg.write_text(
        cloud_cfg.read_text()
        .replace(f"{certs}/cloud-key.pem", f"{certs}/rogue/cloud-key.pem")
        .replace(f"{certs}/cloud.pem", f"{certs}/rogue/cloud.pem")
    )
    with pytest.raises(TransportError):
        with Bus(SessionSettings(config_file=rogue_cfg)):
            pass

    # No client certificate at all: the router requires one.
    nocert_cfg = tmp_path / "nocert.json5"
    nocert_cfg.write_text(
        cloud_cfg.read_text()
        .replace(f'connect_private_key: "{certs}/cloud-key.pem",', "")
        .replace(f'connect_certificate: "{certs}/cloud.pem",', "")
    )
    with pytest.raises(TransportError):
        with Bus(SessionSettings(config_file=nocert_cfg)):
            pass
