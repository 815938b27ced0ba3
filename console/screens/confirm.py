"""A yes/no question that blocks the dashboard until answered (abort, reset after e-stop)."""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Footer, Static


class ConfirmScreen(ModalScreen[bool]):
    """Answers True on `y`, False on `n` or escape.

    It has no focusable buttons on purpose: nothing in it can swallow the e-stop key,
    which stays live (a priority binding of the app) while the question is open.
    """

    DEFAULT_CSS = """
    ConfirmScreen { align: center middle; }
    ConfirmScreen > Vertical {
        width: 50; height: auto; border: thick $warning; background: $surface; padding: 1 2;
    }
    ConfirmScreen #question { text-style: bold; }
    ConfirmScreen #keys { color: $text-muted; margin-top: 1; }
    """
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("y", "answer(True)", "Yes"),
        Binding("n", "answer(False)", "No", key_display="n/esc"),
        Binding("escape", "answer(False)", "No", show=False),
        # Only so the footer lists it: the app's priority binding takes Space first.
        Binding("space", "app.estop", "E-STOP", key_display="SPC"),
    ]

    def __init__(self, question: str, detail: str = "") -> None:
        super().__init__()
        self.question = question
        """The question asked, e.g. `Abort mission #3?`."""
        self.detail = detail

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(self.question, id="question", markup=False)
            if self.detail:
                yield Static(self.detail, id="detail", markup=False)
            yield Static("y = yes    n / Esc = no", id="keys", markup=False)
        # The dialog's own keys, not the dashboard's underneath.
        yield Footer(compact=True, show_command_palette=False)

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)
