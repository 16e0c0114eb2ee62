"""The optimisation loop every recipe shares: steps under a progress bar, periodic checkpoints, `--resume`.

A run's checkpoints live in `<policies>/.runs/<into>-<key>/`, where the key digests what makes two runs the
same run (recipe, dataset version id, batch size, seed, learning rate, device); `--resume` continues from the
newest one, with the model, optimizer and random-number states it had, so an interrupted and resumed run
ends with the weights an uninterrupted one would have. The folder is removed once the policy is registered.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from flywheel.atomic_files import replace_text
from flywheel.errors import UsageError
from flywheel.locks import held_exclusively
from flywheel.progress import progress_bar
from flywheel.store.staging import crashpoint
from flywheel.train import LATEST, RUN_FILE, RUNS, run_lock

StepFunction = Callable[[], tuple[torch.Tensor, dict[str, float]]]


class RunCheckpoints:
    """The checkpoints of one training run."""

    def __init__(self, folder: Path, *, every: int, identity: dict[str, Any] | None = None,
                 steps: int | None = None) -> None:
        self.folder, self.every, self.identity, self.steps = folder, every, identity, steps

    @classmethod
    def for_run(cls, policies_root: Path, *, into: str, identity: dict[str, Any], every: int,
                steps: int | None = None) -> RunCheckpoints:
        """`steps`, the run's target, is recorded beside `identity` but is not part of it: a resumed run may go on
        to another number of steps."""
        key = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:12]
        return cls(Path(policies_root) / RUNS / f"{into}-{key}", every=every, identity={"into": into, **identity},
                   steps=steps)

    def held(self):
        """Own this run for the duration: two processes training the same run would overwrite each other's
        checkpoints, and `flywheel status` tells a running run from an interrupted one by this lock."""
        return held_exclusively(run_lock(self.folder), remove=True, busy=(
            f"another `flywheel train` of this run is in progress ({self.folder}); wait for it, or train with "
            "another --seed or --into"))

    def latest(self) -> Path | None:
        pointer = self.folder / LATEST
        return self.folder / pointer.read_text(encoding="utf-8").strip() if pointer.is_file() else None

    def save(self, step: int, model: torch.nn.Module, optimizer, generator: torch.Generator,
             logs: list[dict[str, float]]) -> None:
        """Write checkpoint `step` completely, then point `latest` at it, then drop older ones."""
        from safetensors.torch import save_file

        name = f"step-{step:08d}"
        target = self.folder / name
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir(parents=True)
        save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(target / "model.safetensors"))
        torch.save(optimizer.state_dict(), target / "optimizer.pt")
        torch.save({"generator": generator.get_state(), "torch": torch.get_rng_state()}, target / "rng.pt")
        (target / "logs.json").write_text(json.dumps({"step": step, "logs": logs}), encoding="utf-8")
        if self.identity is not None:  # what `flywheel status` says the interrupted run was
            recorded = {**self.identity, **({"steps": self.steps} if self.steps is not None else {})}
            (target / RUN_FILE).write_text(json.dumps(recorded, default=str), encoding="utf-8")
        replace_text(self.folder / LATEST, name)  # the switch to the new checkpoint is atomic
        for old in self.folder.glob("step-*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)

    def restore(self, model: torch.nn.Module, optimizer, generator: torch.Generator) -> list[dict[str, float]]:
        """Load the newest checkpoint into `model`, `optimizer` and the random states; its step logs."""
        from safetensors.torch import load_file

        checkpoint = self.latest()
        if checkpoint is None:
            raise UsageError(f"--resume: no interrupted run with these settings to resume (looked in {self.folder}); "
                             "run without --resume, or with the --seed, --batch-size and data of the interrupted run")
        model.load_state_dict(load_file(str(checkpoint / "model.safetensors")))
        optimizer.load_state_dict(torch.load(checkpoint / "optimizer.pt", weights_only=True))
        states = torch.load(checkpoint / "rng.pt", weights_only=True)
        generator.set_state(states["generator"])
        torch.set_rng_state(states["torch"])
        return json.loads((checkpoint / "logs.json").read_text(encoding="utf-8"))["logs"]

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def run_steps(*, model: torch.nn.Module, optimizer, generator: torch.Generator, steps: int, step: StepFunction,
              checkpoints: RunCheckpoints | None = None, resume: bool = False, progress: bool = False,
              description: str = "training") -> list[dict[str, float]]:
    """Optimise for `steps` steps (or what is left of them after a resumed checkpoint); each step's logs."""
    if not resume and checkpoints is not None:
        checkpoints.clear()  # a fresh start never mixes with an older run's checkpoints
    logs = checkpoints.restore(model, optimizer, generator) if resume and checkpoints is not None else []
    model.train()
    with progress_bar(total=steps, description=description, enabled=progress, unit="step") as advance:
        advance(min(len(logs), steps))
        while len(logs) < steps:
            loss, info = step()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            logs.append(info)
            advance(1, "  ".join(f"{k} {v:.4g}" for k, v in info.items()))
            crashpoint(f"train-step-{len(logs)}")
            if checkpoints is not None and len(logs) % checkpoints.every == 0 and len(logs) < steps:
                checkpoints.save(len(logs), model, optimizer, generator, logs)
    return logs
