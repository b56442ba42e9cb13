"""mTLS + access control from deploy/tls: the cloud's certificate may send goals; nobody else may."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
from progvlm.common import epochs, keys, streams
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


def _roundtrip(bus: Bus) -> None:
    """A liveliness query through this session's link: what the session sent before is processed once it returns."""
    bus.alive(streams.EDGE_ALIVE, K, timeout_s=2.0)


def _until(cond: object, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:  # type: ignore[operator]
        time.sleep(0.05)
    return bool(cond())  # type: ignore[operator]


def _stats(process: str) -> m.Stats:
    return m.Stats(process=process, counters={"n": 1})


def test_presence_tokens_and_statistics_are_declared_and_put_by_role_only(certs, tmp_path, port, run_cli):
    router_cfg = _render("router-mtls.json5", certs, port, tmp_path / "router.json5")
    edge_cfg = _render("edge-mtls.json5", certs, port, tmp_path / "edge.json5")
    cloud_cfg = _render("cloud-mtls.json5", certs, port, tmp_path / "cloud.json5")
    router = run_cli("router", "--config", str(router_cfg), "--duration", "60")
    assert router.stdout is not None and "listening" in router.stdout.readline()
    with Bus(SessionSettings(config_file=edge_cfg)) as edge, Bus(SessionSettings(config_file=cloud_cfg)) as cloud, \
            Bus(SessionSettings(config_file=cloud_cfg)) as cloud_liar, \
            Bus(SessionSettings(config_file=edge_cfg)) as edge_liar:
        heard: dict[str, list[object]] = {"edge": [], "cloud": []}
        for process in heard:
            cloud.subscribe_tagged(streams.STATS, K, lambda _k, msg, ep: heard[msg.process].append(ep), at=process)
        edge.declare_token(streams.EDGE_ALIVE, K)
        cloud.declare_token(streams.CLOUD_ALIVE, None, at="c1")
        # The cloud's certificate pretends the edge is alive and puts the edge's statistics; the edge's
        # pretends to be a cloud and puts the cloud's.
        cloud_liar.declare_token(streams.EDGE_ALIVE, K)
        edge_liar.declare_token(streams.CLOUD_ALIVE, None, at="c1")
        assert _until(lambda: bool(cloud.alive(streams.EDGE_ALIVE, K, timeout_s=0.5)))
        cloud_liar.publisher(streams.STATS, K, at="edge").put(_stats("edge"))
        edge_liar.publisher(streams.STATS, K, at="cloud").put(_stats("cloud"))
        _roundtrip(cloud_liar)
        _roundtrip(edge_liar)
        edge_stats, cloud_stats = edge.publisher(streams.STATS, K, at="edge"), cloud.publisher(streams.STATS, K, at="cloud")
        assert _until(lambda: (edge_stats.put(_stats("edge")), cloud_stats.put(_stats("cloud")))  # type: ignore[func-returns-value]
                      and bool(heard["edge"]) and bool(heard["cloud"]))
        assert set(heard["edge"]) == {edge.epoch} and set(heard["cloud"]) == {cloud.epoch}
        assert [epochs.from_key(k) for k in cloud.alive(streams.EDGE_ALIVE, K)] == [edge.epoch]
        assert [epochs.from_key(k) for k in edge.alive(streams.CLOUD_ALIVE, None)] == [cloud.epoch]


def test_an_edge_listening_in_peer_mode_enforces_the_access_control_itself(certs, tmp_path, port):
    edge_cfg = _render("edge-peer-mtls.json5", certs, port, tmp_path / "edge-peer.json5")
    cloud_cfg = _render("cloud-mtls.json5", certs, port, tmp_path / "cloud.json5")
    # An authenticated peer that is not the cloud: a certificate of the same CA with another role.
    other_cfg = tmp_path / "other.json5"
    other_cfg.write_text(cloud_cfg.read_text().replace(f"{certs}/cloud-key.pem", f"{certs}/router-key.pem")
                         .replace(f"{certs}/cloud.pem", f"{certs}/router.pem"))
    memory: list[str] = []
    with Bus(SessionSettings(config_file=edge_cfg)) as edge:
        edge.declare_token(streams.EDGE_ALIVE, K)
        edge.queryable(streams.GOAL, K, lambda g: m.GoalReply(goal_id=g.goal_id, accepted=True))
        edge.subscribe(streams.MEMORY, K, lambda _k, snap: memory.append(snap.task_id), history=False)
        with Bus(SessionSettings(config_file=cloud_cfg)) as cloud, Bus(SessionSettings(config_file=other_cfg)) as other:
            assert cloud.wait_alive(streams.EDGE_ALIVE, K, timeout_s=15.0), "the cloud never saw the peer edge"
            assert other.wait_alive(streams.EDGE_ALIVE, K, timeout_s=15.0)  # connected and allowed to watch, yet:
            with pytest.raises(QueryTimeoutError):
                other.query(streams.GOAL, K, _goal(), timeout_s=1.5)
            other.publisher(streams.MEMORY, K).put(m.TaskMemorySnapshot(task_id="forged", instruction="", subtasks=[]))
            cloud.declare_token(streams.EDGE_ALIVE, K)  # the cloud may not pretend to be the edge
            _roundtrip(other)
            _roundtrip(cloud)
            reply = cloud.query(streams.GOAL, K, _goal(), timeout_s=3.0)
            assert reply.accepted and reply.goal_id == "g-1"
            pub = cloud.publisher(streams.MEMORY, K)
            assert _until(lambda: pub.put(m.TaskMemorySnapshot(task_id="real", instruction="", subtasks=[])) is not None
                          and "real" in memory)
            assert "forged" not in memory
            assert [epochs.from_key(k) for k in edge.alive(streams.EDGE_ALIVE, K)] == [edge.epoch]
