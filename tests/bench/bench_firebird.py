"""E-stop latency: from `estop()` while a move blocks the driver to the twin having stopped.

The reference, measured in the same run on the same pty and twin, is a bare stop byte
written straight to the serial link with nobody else using it: the floor set by the pty
and the twin's thread. The project's figure adds whatever the driver costs, including
that a move is running in another thread holding the move lock. Medians of repeats.
"""

from __future__ import annotations

import statistics
import threading
import time

from core.grid import Pose
from core.motion import Forward
from core.robot import RobotSpec
from hardware.firebird import FirebirdDriver
from hardware.serialport import SerialLink
from hardware.sim.firebird_twin import FirebirdTwin

REPEATS = 15


def _until_stopped(twin: FirebirdTwin, t0: float, timeout_s: float = 2.0) -> float:
    while twin.moving is not None:
        if time.perf_counter() - t0 > timeout_s:
            raise AssertionError("the twin did not stop")
        time.sleep(0.0001)
    return time.perf_counter() - t0


def _until_moving(twin: FirebirdTwin) -> None:
    end = time.monotonic() + 2.0
    while twin.moving is None:
        assert time.monotonic() < end, "the twin did not start"
        time.sleep(0.0005)


def test_estop_latency_during_a_move() -> None:
    spec = RobotSpec(protocol="keypad", ack_timeout_s=1.0)
    with FirebirdTwin("keypad", spec=spec, start_pose=Pose(0, 0, 0)) as twin:
        link = SerialLink(twin.port, timeout_s=0.02)
        driver = FirebirdDriver(link, spec, start_pose=Pose(0, 0, 0))
        reference: list[float] = []
        project: list[float] = []
        try:
            for _ in range(REPEATS):
                # Reference: the raw link, robot started by hand, stop byte written bare.
                link.write(b"8")
                _until_moving(twin)
                t0 = time.perf_counter()
                link.write(b"5")
                reference.append(_until_stopped(twin, t0))

                # Project: a long move in progress in another thread, then estop().
                mover = threading.Thread(target=driver.move, args=(Forward(5000),))
                mover.start()
                _until_moving(twin)
                t0 = time.perf_counter()
                driver.estop()
                project.append(_until_stopped(twin, t0))
                mover.join(5)
                driver.reset()
        finally:
            driver.close()
    ref_ms = statistics.median(reference) * 1000
    ours_ms = statistics.median(project) * 1000
    print(
        f"\nestop latency (median of {REPEATS}): driver estop() during a move {ours_ms:.2f} ms; "
        f"bare stop byte on the same link {ref_ms:.2f} ms; ratio {ours_ms / ref_ms:.2f}"
    )
    # Generous: a busy shared machine; the point is that estop never waits for the move.
    assert ours_ms < 50.0
    assert ours_ms < ref_ms * 10 + 5.0
