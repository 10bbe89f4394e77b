"""Posterior DataTrees group by group: the one helper that pooling, selection and stacking share."""

from __future__ import annotations

from collections.abc import Callable

import xarray as xr

__all__ = ["map_chain_groups"]


def map_chain_groups(tree: xr.DataTree, transform: Callable[[str, xr.Dataset], xr.Dataset], **attrs) -> xr.DataTree:
    """A DataTree of ``tree``'s groups, each group with a ``chain`` dimension replaced by ``transform(name, data)``
    and the others as they are; the attributes ``tree``'s, updated by ``attrs``."""
    groups = {}
    for name, group in tree.children.items():
        data = group.to_dataset()
        groups[name] = transform(name, data) if "chain" in data.dims else data
    out = xr.DataTree.from_dict(groups)
    out.attrs = {**tree.attrs, **attrs}
    return out
