"""`policies show`'s text: a policy version's card as a person reads it (`--json` gives the whole card)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from flywheel.cli.formatting import SHORT_ID, human_bytes

if TYPE_CHECKING:
    from flywheel.policies.registry import PolicyVersion

_LOSS_NAMES = {"l_main": "L_main", "l_arm": "L_arm", "l_hand": "L_hand", "l_object": "L_object", "mse": "MSE",
               "l2": "L2", "reconstruction": "reconstruction"}


def card_lines(version: PolicyVersion) -> list[str]:
    """The lines `policies show` prints for `version`."""
    card = version.card
    start = "from a fresh start" if card.get("init", "fresh") == "fresh" else f"from {card['init']}"
    settings = ", ".join(part for part in (
        f"batch {card['batch_size']}" if "batch_size" in card else "",
        f"lr {card['learning_rate']:g}" if isinstance(card.get("learning_rate"), (int, float)) else "",
        f"seed {card['seed']}" if "seed" in card else "", card.get("device", ""), start) if part)
    resumed = "; resumed after an interruption" if card.get("resumed") else ""
    steps = card.get("steps", "?")
    lines = [f"{version.label}  {card.get('recipe', '?')}, {steps} step{'' if steps == 1 else 's'} ({settings}){resumed}"]
    if version.tags:
        lines.append(f"  tags       {', '.join(version.tags)}")
    data = [f"{entry.get('ref', '?')} ({str(entry.get('id', ''))[:SHORT_ID]})" for entry in card.get("datasets", [])]
    lines.append(f"  trained on {', '.join(data) or '-'}")
    for key, label in (("tactile_encoder", "tactile"), ("pretrained", "pretrained")):
        if card.get(key):
            lines.append(f"  {label:<10} {card[key]}")
    if card.get("options"):
        lines.append("  options    " + " ".join(f"{key}={value}" for key, value in card["options"]))
    lines.extend(_loss_lines(card.get("losses") or {}))
    who = f" by {card['user']}" if card.get("user") else ""
    lines.append(f"  created    {card.get('created', '?')}{who} (flywheel {card.get('flywheel_version', '?')})")
    files = card.get("files") or []
    if files:
        lines.append(f"  files      {len(files)} besides the card, {human_bytes(sum(entry[2] for entry in files))} "
                     "(`flywheel policies verify` re-hashes them)")
    lines.append(f"  path       {version.path}")
    return lines


def _loss_lines(losses: dict[str, Any]) -> list[str]:
    """The training loss, first to last, and the held-out one, each with the parts the model logs."""
    if not losses:
        return []

    def parts(prefix: str, suffix: str) -> str:
        named = {key[len(prefix):len(key) - len(suffix)]: value for key, value in losses.items()
                 if key.startswith(prefix) and key.endswith(suffix) and key not in ("train_last", "validation")
                 and not isinstance(value, list)}
        order = list(_LOSS_NAMES)  # the main loss first, as the paper writes L = L_main + λ (L_hand + L_arm)
        found = [f"{_LOSS_NAMES.get(part, part)} {_number(named[part])}"
                 for part in sorted(named, key=lambda part: (order.index(part) if part in order else len(order), part))]
        return f" ({', '.join(found)})" if found else ""

    line = f"  losses     train {_number(losses.get('train_first'))} -> {_number(losses.get('train_last'))}"
    held_out = losses.get("validation")
    return [line + parts("", "_last"),
            "  validation none held out" if held_out is None else
            f"  validation {_number(held_out)}" + parts("validation_", "")]


def _number(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, (int, float)) else "?"
