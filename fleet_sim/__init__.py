"""fleet-sim: fleets of drones sharing one radio link for intermittent feedback.

Entry points: the ``fleet-sim`` command (:mod:`fleet_sim.cli`) and, in Python, the API
of :mod:`fleet_sim.api`, exported here:

* :func:`load` - a scenario from a file or data, with overrides (``Scenario.replace``
  changes it and designs it again);
* :func:`run` - simulate it: a :class:`Result` with the summary, tables, time series,
  figures and ``save(folder)``;
* :func:`compare`, :func:`sweep`, :func:`size` - the studies, as DataFrames.

These are imported on first use, so ``import fleet_sim`` stays quick. ``compare`` and
``sweep`` are also the names of submodules (``fleet_sim.compare``, ``fleet_sim.sweep``):
the package keeps the functions under these names (``from fleet_sim.sweep import
run_sweep`` reaches the module as usual).
"""

import sys
import types

from .cache import use_kernel_cache

use_kernel_cache()  # before any kernel is defined (fleet_sim.cache says why)

__version__ = "0.1.0"

__all__ = ["Record", "Result", "Scenario", "compare", "load", "run", "size", "sweep"]

_API = {"Record": "records", "Result": "api", "Scenario": "scenario", "compare": "api", "load": "api",
        "run": "api", "size": "api", "sweep": "api"}


def __getattr__(name: str):
    """The API's names (:data:`__all__`), imported when first asked for."""
    if name in _API:
        from importlib import import_module

        value = getattr(import_module(f".{_API[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """The package module: importing a submodule binds it on the package, which must
    not hide the API function of the same name (``compare``, ``sweep``)."""

    def __setattr__(self, name: str, value) -> None:
        if name in _API and isinstance(value, types.ModuleType):
            return  # the submodule stays in sys.modules; the name is the function's
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
