"""Feedback where the hand is: the outcome of a command, shown next to its control.

Pure: ``Outcome`` is what a control shows (pending, accepted, or refused with the vehicle's
reasons); ``outcome_html`` renders it. The panel keeps one outcome per browser and clears it
at the next action, so what is shown is always the answer to the last thing this operator did.
"""

from __future__ import annotations

import html
from dataclasses import dataclass

from groundstation.preflight import GREEN, RED

PENDING = "#9a6700"


@dataclass(frozen=True, slots=True)
class Outcome:
    control: str  # which control's slot shows it ("arming", "flight", "mission", …)
    action: str  # what was pressed, as shown ("Arm", "Start circle-morph")
    state: str  # "pending", "accepted" or "refused"
    reasons: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.state not in ("pending", "accepted", "refused"):
            raise ValueError(f"outcome state {self.state!r}")


def outcome_of(control: str, action: str, accepted: bool, reasons=()) -> Outcome:
    return Outcome(control, action, "accepted" if accepted else "refused", tuple(reasons))


def outcome_html(o: Outcome | None, control: str) -> str:
    """The slot of ``control``: empty unless the last outcome belongs to it."""
    if o is None or o.control != control:
        return f'<div data-feedback="{html.escape(control)}"></div>'
    colour = {"pending": PENDING, "accepted": GREEN, "refused": RED}[o.state]
    head = {"pending": "sent, waiting for the vehicle…", "accepted": "accepted", "refused": "refused"}[o.state]
    body = "".join(f"<div>• {html.escape(r)}</div>" for r in o.reasons)
    return (f'<div data-feedback="{html.escape(control)}" data-state="{o.state}" style="color:{colour};font-size:0.85em;padding:0 0.75em">'
            f"<b>{html.escape(o.action)}: {head}</b>{body}</div>")
