"""Forged ShmRefs and failing callbacks over a real rclpy graph on loopback: any process on the
domain can publish a `mix3d_msgs/ShmRef`, so a link subscription (and a stage node's) must
survive every forgery: nothing raises out of the executor, nothing blocks it, the cause is
counted, the link stays on shared memory and the next genuine message is delivered intact."""
from __future__ import annotations

import contextlib
import dataclasses
import os
import struct
import threading

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_core.contract import SHM_REF
from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import wait_until
from mix3d_ros.shm_link import LinkPublisher, LinkSubscription
from mix3d_ros.shm_ring import SHM_DIR

pytestmark = pytest.mark.ros


class Graph:
    """Publisher, subscriber and forger nodes, spun in a thread that records every exception
    that leaves the executor (there must be none)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        rclpy.init()
        self.nodes = {n: rclpy.create_node(n) for n in ("forged_pub", "forged_sub", "forger")}
        self.ex = SingleThreadedExecutor()
        for n in self.nodes.values():
            self.ex.add_node(n)
        self.escaped: list[BaseException] = []
        self._start()

    def _start(self):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            try:
                self.ex.spin_once(timeout_sec=0.02)
            except Exception as exc:  # noqa: BLE001 - what the tests assert never happens
                self.escaped.append(exc)

    def _halt(self):
        self._stop.set()
        self._thread.join(timeout=5)

    @contextlib.contextmanager
    def paused(self):
        """Entities are destroyed while nothing spins (rclpy's executor breaks otherwise)."""
        self._halt()
        try:
            yield
        finally:
            self._start()

    def close(self):
        self._halt()
        for n in self.nodes.values():
            n.destroy_node()
        self.rclpy.try_shutdown()


@pytest.fixture(scope="module")
def graph():
    g = Graph()
    yield g
    g.close()


def _bundle(k: int):
    """1.2 MB of conditioning (over LinkPublisher.MIN_SHM_BYTES: it goes by shared memory)."""
    rng = np.random.default_rng(k)
    return contract.bundle_msg({"cond.0": rng.standard_normal((1, 512, 600)).astype(np.float32)}, 1_000_000_000 + k)


def _same(msg, k: int) -> bool:
    return np.array_equal(np.array(contract.bundle_arrays(msg)["cond.0"]), contract.bundle_arrays(_bundle(k))["cond.0"])


def _plant(tag: str):
    return SHM_DIR / f"mix3d_{os.getpid()}_{tag}_0"


def _fifo(path):
    os.mkfifo(path)
    return path


def _truncated(path):
    """A ring's header promising 8 slots of 1 MB, in a 4 kB file."""
    path.write_bytes(struct.pack("8sIIQ", b"MIX3DSHM", 1, 8, 1 << 20).ljust(4096, b"\0"))
    return path


# each forgery: the fields it changes in a genuine ShmRef, given the genuine one and a tmp dir;
# ``made`` collects what it planted (removed, and FIFOs released, afterwards)
def _forge(kind: str, ref, tmp_path, made: list) -> dict:
    if kind == "offset_past_the_mapping":        # the hostile probe's number
        return {"offset": 4611686018427387848}
    if kind == "size_past_the_slot":
        return {"size": 1 << 40}
    if kind == "slot_out_of_range":
        return {"slot": 1_000_000}
    if kind == "another_pid":
        return {"publisher_pid": 1}
    if kind == "path_to_a_fifo":                 # ../../tmp/.../fifo: blocked the node forever
        made.append(_fifo(tmp_path / "fifo"))
        return {"segment": os.path.relpath(made[-1], SHM_DIR)}
    if kind == "fifo_named_as_a_ring":
        made.append(_fifo(_plant("forgedfifo")))
        return {"segment": made[-1].name, "publisher_pid": os.getpid()}
    if kind == "symlink_named_as_a_ring":        # to the genuine ring: still not one a writer made
        made.append(_plant("forgedlink"))
        made[-1].symlink_to(SHM_DIR / ref.segment)
        return {"segment": made[-1].name, "publisher_pid": os.getpid()}
    if kind == "truncated_ring":                 # slot 1 lies past the file's end
        made.append(_truncated(_plant("forgedtrunc")))
        return {"segment": made[-1].name, "publisher_pid": os.getpid(), "slot": 1,
                "offset": 64 + (64 + (1 << 20)) + 64, "size": 100, "generation": 0}
    raise AssertionError(kind)


FORGERIES = ["offset_past_the_mapping", "size_past_the_slot", "slot_out_of_range", "another_pid",
             "path_to_a_fifo", "fifo_named_as_a_ring", "symlink_named_as_a_ring", "truncated_ring"]


def _release(made: list) -> None:
    for path in made:
        if path.is_fifo():   # a reader blocked in open() (the old code) lets go when a writer opens
            try:
                os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        path.unlink(missing_ok=True)


@pytest.mark.parametrize("views", [False, True], ids=["copies", "views"])
@pytest.mark.parametrize("kind", FORGERIES)
def test_a_forged_ref_is_one_counted_drop_and_the_link_goes_on(graph, kind, views, tmp_path):
    topic, qos = f"/forged/{kind}_{int(views)}", tr.qos_reliable(10)
    pub = LinkPublisher(graph.nodes["forged_pub"], tr.BUNDLE, topic, qos)
    got, drops, genuine, made = [], [], [], []
    sub = LinkSubscription(graph.nodes["forged_sub"], tr.BUNDLE, topic, got.append, qos, views=views,
                           on_drop=lambda cause, detail: drops.append((cause, detail)))
    forger = tr.RawPublisher(graph.nodes["forger"], SHM_REF, topic + "/shm", qos)
    tr.raw_subscription(graph.nodes["forger"], SHM_REF, topic + "/shm", genuine.append, qos)
    graph.escaped.clear()
    try:
        wait_until(lambda: pub.refs.get_subscription_count() == 2 and forger.get_subscription_count() == 2,
                   10, "the link and the forger's listener")
        pub.publish(_bundle(0))
        wait_until(lambda: len(got) == 1 and genuine, 10, "the first genuine message")
        forged = dataclasses.replace(genuine[0], **_forge(kind, genuine[0], tmp_path, made))
        forger.publish(forged)
        wait_until(lambda: drops or graph.escaped, 10, "the forged reference's drop")
        assert graph.escaped == [] and len(drops) == 1, (graph.escaped, drops)
        assert drops[0][0] == "bad_message" and "bad shared-memory reference" in drops[0][1], drops
        pub.publish(_bundle(1))
        wait_until(lambda: len(got) == 2, 10, "the genuine message after the forgery")
        assert _same(got[0], 0) and _same(got[1], 1)
        assert sub.received == {"shm": 2, "dds": 0} and sub._shm_sub is not None   # still on shared memory
        assert graph.escaped == [] and len(drops) == 1
    finally:
        _release(made)
        got.clear()
        with graph.paused():
            sub.destroy()
            pub.destroy()


def test_failing_callbacks_and_unparsable_messages_are_counted_on_both_paths(graph):
    """A user callback that raises (on the shared-memory and on the DDS path) and garbage on
    either topic: each one counted drop, never an exception in the executor."""
    topic, qos = "/forged/callbacks", tr.qos_reliable(10)
    pub = LinkPublisher(graph.nodes["forged_pub"], tr.BUNDLE, topic, qos)
    got, drops = [], []

    def callback(msg):
        if contract.stamp_ns(msg.header.stamp) % 2:
            raise RuntimeError("a callback bug")
        got.append(msg)

    sub = LinkSubscription(graph.nodes["forged_sub"], tr.BUNDLE, topic, callback, qos,
                           on_drop=lambda cause, detail: drops.append(cause))
    plain = tr.RawPublisher(graph.nodes["forger"], tr.BUNDLE, topic, qos)
    refs = tr.RawPublisher(graph.nodes["forger"], SHM_REF, topic + "/shm", qos)
    graph.escaped.clear()
    try:
        wait_until(lambda: plain.get_subscription_count() == 1 and refs.get_subscription_count() == 1, 10,
                   "the link subscriber")
        pub.publish(_bundle(1))                     # by shared memory: its callback raises
        wait_until(lambda: drops or graph.escaped, 10, "the failing shm callback")
        plain.publish(_bundle(3))                   # by DDS (a plain publisher): raises too
        wait_until(lambda: len(drops) == 2 or graph.escaped, 10, "the failing dds callback")
        plain.publish_raw(b"\x00\x01\x00\x00garbage")
        refs.publish_raw(b"\x00\x01\x00\x00garbage")
        wait_until(lambda: len(drops) == 4 or graph.escaped, 10, "the unparsable messages")
        assert graph.escaped == [] and sorted(drops) == ["bad_message", "bad_message", "error", "error"], drops
        pub.publish(_bundle(2))
        plain.publish(_bundle(4))
        wait_until(lambda: len(got) == 2, 10, "the next messages on both paths")
        assert _same(got[0], 2) and _same(got[1], 4) and sub.received == {"shm": 2, "dds": 2}
        assert graph.escaped == []
    finally:
        with graph.paused():
            sub.destroy()
            pub.destroy()


def test_a_bare_raw_subscription_counts_what_its_callback_raises(graph):
    topic, qos = "/forged/raw", tr.qos_reliable(10)
    got, drops = [], []

    def callback(msg):
        if msg.data == "boom":
            raise ValueError("a callback bug")
        got.append(msg.data)

    tr.raw_subscription(graph.nodes["forged_sub"], tr.STRING, topic, callback, qos,
                        on_drop=lambda cause, detail: drops.append((cause, detail)))
    pub = tr.RawPublisher(graph.nodes["forger"], tr.STRING, topic, qos)
    graph.escaped.clear()
    wait_until(lambda: pub.get_subscription_count() == 1, 10, "the subscriber")
    before = tr.DROPPED[(topic, "error")]
    pub.publish(tr.msg_type(tr.STRING)(data="boom"))
    pub.publish(tr.msg_type(tr.STRING)(data="fine"))
    wait_until(lambda: got or graph.escaped, 10, "the message after the failing one")
    assert graph.escaped == [] and got == ["fine"]
    assert [c for c, _ in drops] == ["error"] and "ValueError: a callback bug" in drops[0][1]
    assert tr.DROPPED[(topic, "error")] == before + 1


def test_a_stage_node_counts_forged_refs_and_keeps_running(graph):
    """The same forgery at a `Stage`'s own link subscription (`Stage.subscribe`, as every stage
    node reads its large inputs): counted on the node's /diagnostics as bad_message, the node's
    executor never sees it, the next genuine message reaches the stage's callback."""
    from mix3d_ros.nodes.stage import Stage

    topic, qos = "/forged/stage", tr.qos_reliable(10)

    class Reader(Stage):
        NAME = "forged_ref_stage"

        def setup(self):
            self.got = []
            self.subscribe(tr.BUNDLE, topic, self.got.append, qos, views=True)

    with graph.paused():
        stage = Reader()
        graph.ex.add_node(stage.node)
    pub = LinkPublisher(graph.nodes["forged_pub"], tr.BUNDLE, topic, qos)
    forger = tr.RawPublisher(graph.nodes["forger"], SHM_REF, topic + "/shm", qos)
    genuine = []
    tr.raw_subscription(graph.nodes["forger"], SHM_REF, topic + "/shm", genuine.append, qos)
    graph.escaped.clear()
    try:
        wait_until(lambda: pub.refs.get_subscription_count() == 2, 10, "the stage's link")
        pub.publish(_bundle(0))
        wait_until(lambda: len(stage.got) == 1 and genuine, 10, "the first genuine message")
        for change in ({"offset": 4611686018427387848}, {"segment": "../../tmp/x/fifo"}, {"size": 1 << 40}):
            forger.publish(dataclasses.replace(genuine[0], **change))
        wait_until(lambda: stage.monitor.drops["bad_message"] == 3 or graph.escaped, 10, "3 bad_message drops")
        pub.publish(_bundle(1))
        wait_until(lambda: len(stage.got) == 2, 10, "the genuine message after the forgeries")
        assert _same(stage.got[1], 1) and graph.escaped == []
        assert sum(stage.monitor.drops.values()) == 3
        level, message, values = stage.monitor.status()          # what /diagnostics carries
        assert values["drops_bad_message"] == "3" and "3 inputs failed" in message, (message, values)
    finally:
        with graph.paused():
            graph.ex.remove_node(stage.node)
            stage.destroy()
            pub.destroy()
