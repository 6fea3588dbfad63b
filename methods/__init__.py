"""Method adapters behind one small interface, picked by name from a registry.

Adapters live in this package (one module per method) and register themselves with
:func:`register`; ``bopdist eval --method NAME`` looks them up with :func:`get_method` and builds
one with ``factory(**parameters)`` (from ``--param KEY=VALUE`` / ``--config FILE``). An adapter
implements :class:`bopdist_eval.evaluate.harness.PoseDistributionMethod`: ``name``,
``config() -> dict`` and ``predict(CropRequest) -> PosePrediction``.
Adapter modules are imported when their name is first asked for (``ADAPTER_MODULES``), so that
listing or scoring never imports torch.
"""

from __future__ import annotations

from collections.abc import Callable

_REGISTRY: dict[str, Callable] = {}

#: method name -> the module that registers it.
ADAPTER_MODULES = {
    "corr2distrib": "methods.corr2distrib.method",
    "corr2distrib-single": "methods.corr2distrib.method",
    "corr2distrib-oracle": "methods.corr2distrib.oracle",
    "gt-oracle": "methods.baselines.gt",
    "gt-single": "methods.baselines.gt",
    "symmetry-prior": "methods.baselines.bop_csv",
    "bop-csv": "methods.baselines.bop_csv",
    "spyropose": "methods.baselines.spyropose",
    "liepose": "methods.baselines.liepose",
}
#: method name -> the module whose ``run_cli(args)`` runs ``bopdist train METHOD``.
TRAINER_MODULES = {"corr2distrib": "methods.corr2distrib.train"}


def register(name: str):
    """Class decorator: make a method adapter available under ``name``."""

    def decorate(factory):
        if name in _REGISTRY:
            raise ValueError(f"method {name!r} is registered twice")
        _REGISTRY[name] = factory
        return factory

    return decorate


def available_methods() -> list[str]:
    return sorted(set(_REGISTRY) | set(ADAPTER_MODULES))


def get_method(name: str):
    if name not in _REGISTRY and name in ADAPTER_MODULES:
        import importlib

        importlib.import_module(ADAPTER_MODULES[name])
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(available_methods()) or "none registered yet"
        raise KeyError(f"unknown method {name!r} (available: {known})") from None
