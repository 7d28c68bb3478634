"""The model registry: trained policies as directories `<name>/{policy.pt, card.json}`, in two places:
the shipped models (the repository's models/, read only) and the registry's own, where jobs register
theirs (shared.paths.models_dir(): $BEAMLOCK_MODELS, else .beamlock/models/).  One name space: a name
is in one place or the other, never both."""

from __future__ import annotations

import json
import re
import shutil
import tempfile
from pathlib import Path

from shared.paths import MODELS, models_dir

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class RegistryError(ValueError):
    """An unknown or unreadable model; says which and what is there."""


class ModelRegistry:
    def __init__(self, root: Path | None = None, shipped: Path = MODELS):
        self.root = Path(root) if root is not None else models_dir()  # where models are registered
        self.shipped = Path(shipped)

    def _names_in(self, root: Path) -> set[str]:
        return {p.name for p in root.iterdir() if (p / "policy.pt").is_file()} if root.is_dir() else set()

    def names(self) -> list[str]:
        return sorted(self._names_in(self.shipped) | self._names_in(self.root))

    def card(self, name: str) -> dict:
        path = self._dir(name) / "card.json"
        try:
            return json.loads(path.read_text()) if path.is_file() else {}
        except json.JSONDecodeError as exc:
            raise RegistryError(f"model {name!r}: card.json is not JSON ({exc})") from None

    def weights(self, name: str) -> bytes:
        return (self._dir(name) / "policy.pt").read_bytes()

    def list(self) -> list[dict]:
        out = []
        for n in self.names():
            card = self.card(n)
            out.append({"name": n, "policy": card.get("policy", n), "timesteps": card.get("timesteps"),
                        "eval": card.get("eval", {}), "bytes": (self._dir(n) / "policy.pt").stat().st_size})
        return out

    def register(self, name: str, card: dict, weights: bytes) -> Path:
        """A new model, whole or not at all: written beside the others, then renamed into place.  An
        existing name is refused (a registered model never changes under a session using it)."""
        from trainer_svc.train import write_card

        if not isinstance(name, str) or not _NAME.match(name):
            raise RegistryError(f"model name {name!r} must be 1-64 letters, digits, '_', '.', '-', "
                                "starting with a letter or digit")
        if not weights:
            raise RegistryError(f"model {name!r} has no weights")
        target = self.root / name
        if target.exists() or (self.shipped / name).exists():
            raise RegistryError(f"model {name!r} is already registered"
                                + (" (a shipped model)" if (self.shipped / name).exists() else ""))
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=self.root))
        try:
            (tmp / "policy.pt").write_bytes(weights)
            write_card(tmp, {"policy": card.get("policy", name), **card})
            tmp.rename(target)  # atomic; fails if the name appeared meanwhile
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise RegistryError(f"model {name!r} not registered: {exc}") from None
        return target

    def _dir(self, name: str) -> Path:
        if isinstance(name, str) and _NAME.match(name):
            for root in (self.shipped, self.root):
                if (root / name / "policy.pt").is_file():
                    return root / name
        raise RegistryError(f"unknown model {name!r}; known: {', '.join(self.names()) or 'none'}")
