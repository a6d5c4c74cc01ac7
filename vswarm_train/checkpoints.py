"""A training run on disk: its folder with ``args.yaml`` and ``hyp.yaml``, the checkpoints in
``weights/`` (plain tensors, loaded with ``weights_only=True``; ``last.pt`` keeps the one before as
``last.prev.pt``), and the state a resumed run restores from them."""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import torch

from .darknet import load_tensor_file
from .files import atomic_write_bytes, remove_stale_temporaries
from .formats import FormatError, write_yaml
from .schedule import GROUPS, ModelEMA
from .train_config import Hyp, TrainConfig


def checkpoint_state(epoch, model, ema, optimizer, iteration, best, hyp, cfg) -> dict:
    """Everything a resume needs; tensors and plain types only (loads with weights_only)."""
    return {
        "epoch": epoch,  # last completed epoch
        "iteration": iteration,
        "best_fitness": best,
        "model": model.state_dict(),
        "ema": ema.model.state_dict(),
        "ema_updates": ema.updates,
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "hyp": dataclasses.asdict(hyp),
        "cfg": str(cfg.cfg),
    }


def previous_checkpoint(path: Path) -> Path:
    """Where ``save_checkpoint(..., keep_previous=True)`` keeps the one before: last.prev.pt."""
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save_checkpoint(path: Path, state: dict, keep_previous: bool = False) -> None:
    """Write ``state`` to ``path`` atomically; with ``keep_previous``, the checkpoint it
    replaces stays as ``last.prev.pt`` (a hard link, so no copy and no moment without either),
    for a resume to fall back on when ``last.pt`` is later found unreadable."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    previous = previous_checkpoint(path)
    # Already the same file where a run was killed between the two renames (a rename onto a
    # hard link of the same file does nothing and would leave the link behind).
    if keep_previous and path.exists() and not (previous.exists() and previous.samefile(path)):
        link = path.with_name(f".{previous.name}.{os.getpid()}.link.tmp")
        link.unlink(missing_ok=True)
        try:
            os.link(path, link)
        except OSError:  # a file system without hard links: copy
            shutil.copyfile(path, link)
        os.replace(link, previous)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path) -> dict:
    state = load_tensor_file(path)
    if not isinstance(state, dict) or "epoch" not in state:
        raise FormatError(f"{path}: not a vswarm training checkpoint (no 'epoch')")
    return state


def load_resume_checkpoint(run_dir: Path, log: Callable[[str], None]) -> dict | None:
    """``weights/last.pt`` of a run, or, when it cannot be read (cut short by a full disk or a
    copy), the checkpoint before it, ``last.prev.pt``, with a one-line warning; None for a run
    killed before its first checkpoint (it starts again from its first epoch)."""
    last = run_dir / "weights" / "last.pt"
    if not last.exists() and not previous_checkpoint(last).exists():
        if not (run_dir / "args.yaml").exists():
            raise FormatError(f"{last}: file not found")
        log(f"warning: {last}: no checkpoint yet; the run starts again from its first epoch")
        return None
    try:
        return load_checkpoint(last)
    except FormatError as e:
        previous = previous_checkpoint(last)
        if not previous.exists():
            best = run_dir / "weights" / "best.pt"
            keep = f", or from its best weights: `weights` {best}" if best.exists() else ""
            raise FormatError(
                f"{e}. It is the run's only checkpoint, cut short or damaged, so the run "
                f"cannot resume: train it again{keep}"
            ) from e
        state = load_checkpoint(previous)
        log(f"warning: {e}; resuming from {previous} (epoch {state['epoch'] + 1}) instead")
        return state


def remove_run_litter(run_dir: Path, log: Callable[[str], None]) -> None:
    """Temporary files a killed run left in its folder (a checkpoint or results.csv cut off
    before its rename): removed, each named."""
    for folder in (run_dir, run_dir / "weights"):
        for path in remove_stale_temporaries(folder):
            log(f"removed {path}, left by a run that was killed")


def resume_state(
    cfg: TrainConfig, main: bool, log: Callable[[str], None]
) -> tuple[dict | None, Hyp]:
    """The checkpoint a resumed run continues from (None where it was killed before its
    first) and its own hyperparameters; the main process first clears the killed run's
    litter."""
    run_dir = Path(cfg.resume)
    if main:
        remove_run_litter(run_dir, log)
    state = load_resume_checkpoint(run_dir, log)
    if state is None:
        return None, Hyp.load(run_dir / "hyp.yaml")
    return state, Hyp.from_saved(state["hyp"])


def new_run_folder(cfg: TrainConfig, hyp: Hyp, log: Callable[[str], None]) -> Path:
    """``runs/train/<name>`` (``<name>2``... unless ``exist_ok``) with ``args.yaml`` and
    ``hyp.yaml``: made once the model, its weights and the data have loaded, so a bad input
    leaves no run behind."""
    run_dir = cfg.run_dir()
    remove_run_litter(run_dir, log)
    (run_dir / "weights").mkdir(parents=True, exist_ok=True)
    args = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    # Absolute paths: a resume may start from another working directory.
    write_yaml(
        run_dir / "args.yaml",
        {k: str(v.resolve()) if isinstance(v, Path) else v for k, v in args.items()},
    )
    write_yaml(run_dir / "hyp.yaml", dataclasses.asdict(hyp))
    return run_dir


def restore(state: dict, model, ema: ModelEMA | None, optimizer) -> tuple[int, int, float]:
    """Load a checkpoint's full state; returns (first epoch to run, iteration, best AP@0.5).

    The learning rate is not state: ``schedule.get_lr`` computes it from the iteration (a
    checkpoint's "scheduler", written before, is not read)."""
    model.load_state_dict(state["model"])
    if ema is not None:
        ema.model.load_state_dict(state["ema"])
        ema.updates = state["ema_updates"]
    optimizer.load_state_dict(state["optimizer"])
    for g, name in zip(optimizer.param_groups, GROUPS, strict=True):
        g["name"] = name  # an older checkpoint's groups had no names; the order is the same
    torch.set_rng_state(state["torch_rng"])
    return state["epoch"] + 1, state["iteration"], state["best_fitness"]
