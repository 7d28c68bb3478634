"""trainer_svc on the bus: the model registry (list, fetch weights and card)."""

from __future__ import annotations

from services.runtime import ServiceRuntime
from shared.messages import ModelBlob, ModelList, ModelQuery, Reply
from trainer_svc.registry import ModelRegistry, RegistryError


class TrainerService:
    def __init__(self, rt: ServiceRuntime, config, registry: ModelRegistry | None = None):
        if registry is None:
            models = getattr(rt.args, "models", None)
            registry = ModelRegistry(models) if models else ModelRegistry()
        self.registry = registry
        rt.bus.serve(rt.keys.query("trainer", "models"), lambda *_: ModelList(models=self.registry.list()), rt.worker)
        rt.bus.serve(rt.keys.query("trainer", "model"), self.on_model, rt.worker)

    def on_model(self, parts, env, q: ModelQuery):
        try:
            return ModelBlob(name=q.name, card=self.registry.card(q.name), weights=self.registry.weights(q.name))
        except RegistryError as exc:
            return Reply(accepted=False, reason=str(exc))

    def state(self) -> dict:
        return {"models": self.registry.names(), "root": str(self.registry.root)}

    def close(self) -> None:
        pass


def build(rt: ServiceRuntime, config) -> TrainerService:
    return TrainerService(rt, config)
