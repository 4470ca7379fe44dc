"""Reading weight files strictly, with errors that name the file, the key and the fix.

The authors' first code loaded the Pl@ntNet checkpoint non-strictly under the wrong key and
silently embedded with a random network (ARCHITECTURE §4). Here every key and shape must match,
and the file is identified by hash so embeddings from different weights never mix.
"""

from __future__ import annotations

import hashlib
import io
import pickle
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from .identity import HASH_CHARS, file_sha256  # noqa: F401 (file_sha256: importable from here too)

PLANTNET_KEYS = ("epoch", "model", "optimizer")
class WeightsError(ValueError):
    """A weights file is missing, unreadable, or does not fit the architecture exactly."""


def read_weights_file(path: Path, what: str) -> tuple[object, str]:
    """``torch.load(weights_only=True)`` on CPU, with the path in every failure.

    The bytes are read once and both hashed and loaded, so the hash always names the weights
    actually in use.

    Args:
        path: the file.
        what: a description for messages, e.g. "Pl@ntNet-300K ResNet50 checkpoint".

    Returns:
        (the unpickled object, first 16 hex digits of the file's SHA-256).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise WeightsError(
            f"{what} not found: looked at {path.resolve()}"
            + (" (a directory, not a file)" if path.is_dir() else "")
            + "; set the backbone's 'weights' to the file's path"
        )
    data = path.read_bytes()
    try:
        obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as e:
        raise WeightsError(
            f"cannot read {what} {path}: {type(e).__name__}: {_first_line(e)}"
        ) from e
    return obj, hashlib.sha256(data).hexdigest()[:HASH_CHARS]


def plantnet_state_dict(ckpt: object, path: Path) -> Mapping[str, torch.Tensor]:
    """Takes ``ckpt["model"]`` from a Pl@ntNet-300K release checkpoint.

    The release is a ``torch.save`` dict with keys ``epoch``, ``model`` and ``optimizer``;
    anything else is refused, naming what was found, rather than guessed at.
    """
    if not isinstance(ckpt, Mapping):
        raise WeightsError(
            f"{path}: expected a dict with keys {list(PLANTNET_KEYS)}, got {type(ckpt).__name__}"
        )
    if "model" in ckpt:
        model = ckpt["model"]
        if not isinstance(model, Mapping):
            raise WeightsError(
                f"{path}: ckpt['model'] is a {type(model).__name__}, not a state_dict"
            )
        return model
    top = sorted(map(str, ckpt))
    if "state_dict" in ckpt:
        raise WeightsError(
            f"{path}: the top-level key is 'state_dict' instead of 'model' (keys {top}); "
            f"this is not the Pl@ntNet-300K release format {list(PLANTNET_KEYS)}. Re-save it "
            "as torch.save({'model': state_dict}, path) if it is the same ResNet50"
        )
    if any(str(k).endswith(".weight") for k in ckpt):
        raise WeightsError(
            f"{path}: a bare state_dict, not the Pl@ntNet-300K release format "
            f"{list(PLANTNET_KEYS)}; re-save it as torch.save({{'model': state_dict}}, path)"
        )
    raise WeightsError(f"{path}: no 'model' key; found {top}, expected {list(PLANTNET_KEYS)}")


def save_plantnet_checkpoint(state: Mapping[str, torch.Tensor], path: Path, epoch: int = 0) -> None:
    """Writes ``state`` in the Pl@ntNet-300K release layout ``{"epoch", "model", "optimizer"}``."""
    torch.save({"epoch": epoch, "model": dict(state), "optimizer": {}}, path)


def check_state_dict(
    model: nn.Module,
    state: Mapping[str, torch.Tensor],
    source: str,
    classifier: str | None = None,
) -> None:
    """Raises WeightsError unless ``state`` fits ``model`` key for key and shape for shape.

    Args:
        model: the architecture to load into.
        state: the state_dict read from the file.
        source: the file, for messages.
        classifier: name of the final Linear (e.g. "fc"), so a class-count mismatch is
            reported as such instead of as a bare shape error.
    """
    expected = model.state_dict()
    got = {str(k): v for k, v in state.items()}
    if got and all(k.startswith("module.") for k in got):
        raise WeightsError(
            f"{source}: every key starts with 'module.' (saved from DataParallel); strip the "
            "prefix and save again"
        )
    not_tensors = [k for k, v in got.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise WeightsError(f"{source}: values are not tensors for {_listing(not_tensors)}")
    if classifier is not None and f"{classifier}.weight" in got:
        n_expected = expected[f"{classifier}.weight"].shape[0]
        n_got = tuple(got[f"{classifier}.weight"].shape)[0]
        if n_got != n_expected:
            raise WeightsError(
                f"{source}: wrong class count in '{classifier}.weight': expected "
                f"{n_expected} got {n_got}; these are not the weights this backbone expects"
            )
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing key(s) {_listing(missing)}")
        if unexpected:
            parts.append(f"unexpected key(s) {_listing(unexpected)}")
        hint = " (renamed?)" if missing and unexpected else ""
        raise WeightsError(f"{source}: {'; '.join(parts)}{hint}; refusing a partial load")
    wrong = [
        f"'{k}' is {tuple(got[k].shape)}, expected {tuple(v.shape)}"
        for k, v in expected.items()
        if tuple(got[k].shape) != tuple(v.shape)
    ]
    if wrong:
        raise WeightsError(f"{source}: shape mismatch: {_listing(wrong)}")


def load_strict(
    model: nn.Module, state: Mapping[str, torch.Tensor], source: str, classifier: str | None = None
) -> None:
    """Checks with clear messages, then loads with ``strict=True`` as a second guard."""
    check_state_dict(model, state, source, classifier)
    model.load_state_dict(state, strict=True)


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0] if lines else "(no message; empty or cut-off file?)"


def _listing(items: list[str], limit: int = 5) -> str:
    shown = ", ".join(f"'{i}'" if not i.startswith("'") else i for i in items[:limit])
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return shown + more
