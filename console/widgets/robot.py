"""The robot panel: state, pose, current leg and command, mission progress, battery, links."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from console.widgets.model import ConsoleState

ROBOT_STYLE = {
    "idle": "green",
    "driving": "bold cyan",
    "inspecting": "bold cyan",
    "returning": "cyan",
    "estopped": "bold white on red",
    "fault": "bold white on red",
}
ROBOT_LABEL = {"estopped": "E-STOPPED", "fault": "FAULT"}
LOW_BATTERY_V = 10.5


def robot_text(state: ConsoleState) -> Text:
    """What the robot panel shows, as plain lines (pure: testable without an app)."""
    robot = state.robot
    out = Text()
    out.append("State    ")
    out.append(
        f" {ROBOT_LABEL.get(robot.state, robot.state)} ", style=ROBOT_STYLE.get(robot.state, "")
    )
    if robot.battery_v is not None:
        low = robot.battery_v < LOW_BATTERY_V
        out.append("   battery ")
        out.append(f"{robot.battery_v:.1f} V", style="bold red" if low else "")
    out.append("\nPose     ")
    if robot.pose is not None:
        p = robot.pose
        out.append(f"{p.x_mm:.0f},{p.y_mm:.0f} mm  {p.heading_deg:.0f}°")
    else:
        out.append("unknown", style="dim")
    if robot.cell is not None:
        out.append(f"  cell {robot.cell[0]},{robot.cell[1]}", style="dim")
    out.append("\nMission  ")
    mission = state.mission
    if mission is None:
        out.append("none", style="dim")
    else:
        out.append(f"#{mission.id} {', '.join(mission.subfields)}")
        if mission.legs:
            out.append(f"  leg {mission.leg or 0} of {mission.legs}", style="bold")
        if mission.command:
            out.append(f"  {mission.command}")
    queued = state.queued()
    if queued:
        names = "; ".join(f"#{m.id} {','.join(m.subfields)}" for m in queued[:4])
        more = f" +{len(queued) - 4}" if len(queued) > 4 else ""
        out.append(f"\nQueued   {names}{more}")
    out.append("\nLinks    ")
    if not state.links:
        out.append("unknown", style="dim")
    for i, (name, link) in enumerate(sorted(state.links.items())):
        if i:
            out.append("  ")
        out.append(f"{name} ")
        out.append(link, style="green" if link == "up" else "bold red")
    out.append("  auto ")
    if state.auto_dispatch is None:
        out.append("?", style="dim")
    else:
        out.append(
            "on" if state.auto_dispatch else "off",
            style="bold" if state.auto_dispatch else "yellow",
        )
    return out


class RobotPanel(Static):
    """Shows `robot_text` of the console state."""

    DEFAULT_CSS = """
    RobotPanel { height: auto; }
    """

    def show(self, state: ConsoleState) -> None:
        self.update(robot_text(state))
