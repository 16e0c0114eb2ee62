"""Collection modes: who drives the arm and the hand, what the task is and how success is judged."""

from __future__ import annotations

from dataclasses import dataclass

from flywheel.errors import UsageError

PICK_PLACE = "pick up the object on the table and place it in the box"
PICK_ELSEWHERE = "pick up the object on the table and place it elsewhere"
GRASP_HOLD = "grasp the object on the table and hold it"
# corrective mode: the policy's time alone; as long as a `flywheel eval` trial, so an episode the policy finishes
# alone is one an evaluation would count
DEFAULT_TAKEOVER_S = 20.0


@dataclass(frozen=True)
class Mode:
    name: str
    instruction: str
    script: str  # the scripted operator's task: pick-place or pick-lift
    floating_hand: bool
    operator_is_human: bool  # False: an autonomous script positions the arm (force-control)
    default_copilot: str
    description: str
    policy_drives: bool = False  # a trained policy drives first; the operator corrects it (--policy)


MODES = {m.name: m for m in (
    Mode("force-control", GRASP_HOLD, "pick-lift", False, False, "force",
         "a script positions the arm; the hand closes on the object with the force-adaptive rule (D_lstm)"),
    Mode("teleop", PICK_PLACE, "pick-place", False, True, "synergy",
         "the operator drives arm and hand (a retargeted grasp synergy): D_lstm part 2, full-teleop baseline"),
    Mode("handheld", PICK_ELSEWHERE, "pick-lift", True, True, "force",
         "the operator moves a free-floating hand; the copilot grasps (D_hand)"),
    Mode("shared-autonomy", PICK_PLACE, "pick-place", False, True, "force",
         "the operator drives the arm, the copilot the hand (D_uni)"),
    Mode("corrective", PICK_PLACE, "pick-place", False, True, "force",
         "a trained policy drives arm and hand; on failure the operator takes over with the copilot (D^(k))",
         policy_drives=True),
)}


def mode(name: str) -> Mode:
    try:
        return MODES[name]
    except KeyError:
        raise UsageError(f"unknown mode {name!r}; choose one of {', '.join(MODES)}") from None
