"""Every ``UserError`` survives pickling (errors cross from generation workers to the CLI)."""

from __future__ import annotations

import importlib
import inspect
import pickle

import pytest

from coperception_uavs.core.errors import UserError

#: Modules that define UserError subclasses (imported so that __subclasses__ sees them).
_MODULES = ("coperception_uavs.core.errors", "model.runtime.checkpoint", "model.training.train")


def _all_user_errors() -> list[type[UserError]]:
    for name in _MODULES:
        importlib.import_module(name)
    found, todo = [], [UserError]
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return sorted(found, key=lambda c: c.__qualname__)


def _instance(cls: type[UserError]) -> UserError:
    """An instance with a distinct string for every constructor argument."""
    if cls.__init__ is Exception.__init__:
        return cls("the message")
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return cls(*(f"arg{i}" for i, _ in enumerate(params)))


def test_the_known_errors_are_found() -> None:
    names = {c.__name__ for c in _all_user_errors()}
    assert {"UserError", "ConfigError", "DatasetError", "FlightError"} <= names


@pytest.mark.parametrize("cls", _all_user_errors(), ids=lambda c: c.__name__)
def test_user_error_round_trips_through_pickle(cls: type[UserError]) -> None:
    error = _instance(cls)
    again = pickle.loads(pickle.dumps(error))
    assert type(again) is cls
    assert str(again) == str(error)
    assert vars(again) == vars(error)
