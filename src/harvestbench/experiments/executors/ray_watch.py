"""What the Ray driver cannot run without: its own raylet (the node it runs on, which holds the
object store). When it is gone, Ray ends the driver's process within seconds (at the next use of
the object store, or when the GCS declares the node dead), so the executor checks it before each
submission and every `WATCH_EVERY_S` while samples run, and stops at once (`ClusterLost`) rather
than touch Ray again. It runs in the driver process (a child of the run's): when Ray wins the
race and ends that process, the run's process records the same samples, so the watch only makes
the common case a clean stop. The GCS is not watched: a run whose GCS was killed went on to finish here
(its leased workers kept working), and a GCS with fault tolerance comes back."""

from __future__ import annotations

import socket
import time

import ray

WATCH_EVERY_S = 0.25  # the watcher's period while samples run
FRESH_S = 0.02  # a submission reuses a check this recent (a TCP connection per check, not per task)


class ClusterLost(Exception):
    """The driver's raylet stopped answering: nothing more can run on this cluster."""


def answers(address: tuple[str, int]) -> bool:
    """Whether something accepts a TCP connection at `address` (a dead process: refused at once)."""
    try:
        with socket.create_connection(address, timeout=1.0):
            return True
    except TimeoutError:  # a slow or loaded machine, not a dead process
        return True
    except OSError:
        return False


class Watch:
    """The addresses the driver needs, (host, port) by name; `check` raises `ClusterLost` from
    the first time one of them refuses a connection."""

    def __init__(self, vital: dict[str, tuple[str, int]]) -> None:
        self.vital = vital
        self.lost: ClusterLost | None = None
        self._checked = -1.0  # time.monotonic() of the last check

    @classmethod
    def of_driver(cls, watched: bool = True) -> Watch:
        """The connected driver's raylet (nothing when not `watched`: Ray Client)."""
        vital: dict[str, tuple[str, int]] = {}
        if not watched:
            return cls(vital)
        context = ray.get_runtime_context()
        me = context.get_node_id()
        for node in ray.nodes():  # type: ignore[no-untyped-call]
            if node.get("NodeID") == me and node.get("NodeManagerPort"):
                vital["raylet"] = (str(node["NodeManagerAddress"]), int(node["NodeManagerPort"]))
        return cls(vital)

    def check(self, fresh_s: float = 0.0) -> None:
        """Raise `ClusterLost` if an address refuses a connection (or did before); a check less
        than `fresh_s` old stands."""
        if self.lost is None and time.monotonic() - self._checked >= fresh_s:
            self._checked = time.monotonic()
            dead = [f"{name} {host}:{port}" for name, (host, port) in self.vital.items() if not answers((host, port))]
            if dead:
                self.lost = ClusterLost(f"ray: the {' and the '.join(dead)} stopped answering; rerun to retry")
        if self.lost is not None:
            raise self.lost

    def gone(self, fresh_s: float = 0.0) -> bool:
        """Whether `check` raises."""
        try:
            self.check(fresh_s)
        except ClusterLost:
            return True
        return False
