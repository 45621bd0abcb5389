"""Settings records from configuration nodes.

Every setting has one default: the field default of the frozen record (a dataclass) of the layer that uses
it. The Hydra schema (:mod:`graspnet_affordance.config`) is generated from these records, and the tasks build
the records from their config nodes with :func:`to_record`, so a partial node, a plain dict or no node at all
gives the library's defaults, never a second set.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

from graspnet_affordance.errors import UserError

R = TypeVar("R")

__all__ = ["to_record", "plain", "record_or_error"]


def plain(node: Any) -> Any:
    """A config node (OmegaConf ``DictConfig`` / ``ListConfig``, or plain containers) as plain Python values."""
    if type(node).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf

        return OmegaConf.to_container(node, resolve=True)
    if isinstance(node, Mapping):
        return {k: plain(v) for k, v in node.items()}
    if isinstance(node, (list, tuple)):
        return [plain(v) for v in node]
    return node


def to_record(record: type[R], node: Mapping | None) -> R:
    """The record ``record`` from its config node; keys the node lacks keep the record's defaults.

    Lists become tuples where the field's default is a tuple (YAML has no tuples), and a field whose default is
    itself a record is built from the sub-node the same way. An unknown key is a ``TypeError`` naming it."""
    if node is None:
        return record()
    values = dict(plain(node))
    fields = {f.name: f for f in dataclasses.fields(record)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise TypeError(f"unknown setting(s) {unknown} for {record.__name__}; known: {', '.join(fields)}")
    for name, f in fields.items():
        if name not in values:
            continue
        if isinstance(f.default, tuple) and isinstance(values[name], list):
            values[name] = tuple(values[name])
        elif dataclasses.is_dataclass(f.default) and isinstance(values[name], Mapping):
            values[name] = to_record(type(f.default), values[name])
    return record(**values)


def record_or_error(record: type[R], node: Mapping | None, key: str) -> R:
    """:func:`to_record`, with a bad value turned into one :class:`~graspnet_affordance.errors.UserError` line
    naming the config key (``key``) and what is wrong."""
    try:
        return to_record(record, node)
    except (TypeError, ValueError) as err:
        head, sep, rest = str(err).partition(": ")
        if sep and head in {f.name for f in dataclasses.fields(record)}:  # "field: ..." names its key
            raise UserError(f"{key}.{head}: {rest}") from None
        raise UserError(f"{key}: {err}") from None
