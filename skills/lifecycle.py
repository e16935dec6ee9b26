"""The lifecycle of one skill instance, as a ``transitions`` state machine.

Why a real state machine: the runner, the teach command and a UI all ask "what is this skill doing
now?" and must not, say, execute a skill that is half-way through teaching or resume one that was
never paused. Illegal transitions raise ``transitions.MachineError`` instead of silently
corrupting the state.

    idle ──teach──▶ teaching ──taught──▶ taught ──start──▶ executing ──succeed──▶ succeeded
                      │ cancel_teach → idle               │  ▲ pause/resume ▼     fail ──▶ failed
                      └ fail → failed                     └──── paused ──── abort ──▶ aborted
A finished instance (succeeded, failed, aborted) may ``start`` again directly — a task step runs
many times — or go back to ``taught`` with ``rearm``.
"""

from __future__ import annotations

from transitions import Machine

STATES = ["idle", "teaching", "taught", "executing", "paused", "succeeded", "failed", "aborted"]

TRANSITIONS = [
    {"trigger": "teach", "source": ["idle", "taught", "succeeded", "failed", "aborted"],
     "dest": "teaching"},
    {"trigger": "taught", "source": "teaching", "dest": "taught"},
    {"trigger": "cancel_teach", "source": "teaching", "dest": "idle"},
    {"trigger": "load", "source": ["idle", "taught", "succeeded", "failed", "aborted"],
     "dest": "taught"},
    # a finished instance may start again directly (a task step runs many times)
    {"trigger": "start", "source": ["taught", "succeeded", "failed", "aborted"],
     "dest": "executing"},
    {"trigger": "pause", "source": "executing", "dest": "paused"},
    {"trigger": "resume", "source": "paused", "dest": "executing"},
    {"trigger": "succeed", "source": "executing", "dest": "succeeded"},
    {"trigger": "fail", "source": ["executing", "teaching", "paused"], "dest": "failed"},
    {"trigger": "abort", "source": ["executing", "paused", "teaching"], "dest": "aborted"},
    {"trigger": "rearm", "source": ["succeeded", "failed", "aborted", "taught"], "dest": "taught"},
    {"trigger": "reset", "source": "*", "dest": "idle"},
]


class Lifecycle:
    """State holder; ``self.state`` is one of ``STATES``. ``history`` keeps the last states."""

    def __init__(self, name: str = "skill", initial: str = "idle") -> None:
        self.name = name
        self.history: list[str] = []
        self.machine = Machine(model=self, states=STATES, transitions=TRANSITIONS,
                               initial=initial, auto_transitions=False,
                               after_state_change="_record")

    def _record(self) -> None:
        self.history.append(self.state)  # type: ignore[attr-defined]
        if len(self.history) > 64:
            del self.history[:32]
