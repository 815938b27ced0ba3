"""`AsyncFirebird`: the Firebird driver as a `core.devices.RobotLink` on the engine's loop.

Moves run in a worker thread of their own; stop and e-stop are written on the loop's
thread at once (docs/safety.md, invariant 4).
"""

from __future__ import annotations

import asyncio
import contextlib
from concurrent.futures import ThreadPoolExecutor

from core.devices import MoveOutcome
from core.errors import DeviceError
from core.grid import Pose
from core.motion import Command
from hardware.firebird import FirebirdDriver


class AsyncFirebird:
    """`core.devices.RobotLink` over a `FirebirdDriver`.

    Moves run one at a time in a dedicated worker thread; stop and e-stop are written on
    the caller's thread at once (they never block) and never wait for the running move.
    """

    def __init__(self, driver: FirebirdDriver) -> None:
        self.driver = driver
        self._mover = ThreadPoolExecutor(max_workers=1, thread_name_prefix="firebird-move")

    async def move(self, command: Command) -> MoveOutcome:
        """Execute one command in the mover thread.

        Cancelling the awaiting task stops the robot (the thread's move then ends with
        reason `abort`); it never leaves the robot driving unattended.
        """
        loop = asyncio.get_running_loop()
        future = loop.run_in_executor(self._mover, self.driver.move, command)
        try:
            return await asyncio.shield(future)
        except asyncio.CancelledError:
            with contextlib.suppress(DeviceError):
                self.driver.stop()
            raise

    async def stop(self) -> None:
        # Called on the loop itself: the stop's write never blocks, and a thread pool busy
        # with other work (map rebuilds, the store) must not hold it up.
        self.driver.stop()

    async def estop(self) -> None:
        self.driver.estop()

    async def reset(self) -> None:
        self.driver.reset()

    async def ping(self) -> bool:
        return await asyncio.to_thread(self.driver.ping)

    async def battery_v(self) -> float | None:
        return await asyncio.to_thread(self.driver.battery_v)

    async def heartbeat(self) -> bool:
        return await asyncio.to_thread(self.driver.heartbeat)

    @property
    def pose(self) -> Pose:
        return self.driver.pose

    @property
    def estopped(self) -> bool:
        return self.driver.estopped

    async def close(self) -> None:
        await asyncio.to_thread(self.driver.close)
        self._mover.shutdown(wait=False, cancel_futures=True)
