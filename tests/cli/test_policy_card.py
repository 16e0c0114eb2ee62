"""`policies show`'s text: what a person reads of a card, each figure from the card itself."""

import dataclasses

from flywheel.cli.policy_card import card_lines


def test_a_vla_card_reads_with_each_loss_part(trained):
    _, vla, _ = trained
    card = vla.card
    lines = card_lines(vla)
    assert lines[0] == (f"pi_uni@v1  uni-ahfe, 4 steps (batch 4, lr {card['learning_rate']:g}, seed 0, cpu, "
                        "from a fresh start)")
    (data,) = card["datasets"]
    assert f"  trained on {data['ref']} ({data['id'][:12]})" in lines
    losses = next(line for line in lines if line.startswith("  losses"))
    assert losses.startswith(f"  losses     train {card['losses']['train_first']:.4g} -> "
                             f"{card['losses']['train_last']:.4g} (L_main {card['losses']['l_main_last']:.4g}, "
                             f"L_arm {card['losses']['l_arm_last']:.4g}, L_hand {card['losses']['l_hand_last']:.4g}")
    assert lines[-1] == f"  path       {vla.path}" and not any("tags" in line for line in lines)
    tagged = card_lines(dataclasses.replace(vla, tags=("deployed", "best")))
    assert tagged[1] == "  tags       deployed, best"


def test_a_card_without_validation_or_parts_says_so(trained):
    _, _, lstm = trained
    card = {**lstm.card, "losses": {**lstm.card["losses"], "validation": None}, "resumed": True, "user": "ana"}
    lines = card_lines(dataclasses.replace(lstm, card=card))
    assert lines[0].startswith("hand@v1  lstm, 2 steps (batch 2,") and lines[0].endswith("; resumed after an interruption")
    assert "  validation none held out" in lines
    assert any(line.startswith("  created ") and " by ana (flywheel " in line for line in lines)
    bare = card_lines(dataclasses.replace(lstm, card={"recipe": "lstm", "steps": 3, "datasets": []}))
    assert bare[0] == "hand@v1  lstm, 3 steps (from a fresh start)" and "  trained on -" in bare
