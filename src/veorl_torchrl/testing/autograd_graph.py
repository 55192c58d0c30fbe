"""What an autograd graph holds, for tests that check how a result will be differentiated."""

from __future__ import annotations

from torch import Tensor

__all__ = ["graph_node_names"]


def graph_node_names(tensor: Tensor) -> set[str]:
    """The class names of every node in ``tensor``'s backward graph (e.g. ``"CopySlices"``, which an in-place op on
    a view records, and which clones the view's whole base tensor in the backward pass)."""
    names, stack, seen = set(), [tensor.grad_fn], set()
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(next_node for next_node, _ in node.next_functions)
    return names
