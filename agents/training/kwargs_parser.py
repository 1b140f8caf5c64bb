"""rl-zoo3's ``policy_kwargs`` string, read without ``eval``.

rl-zoo3 writes policy_kwargs as a Python expression, e.g.
``"dict(log_std_init=-1.5, ortho_init=True, net_arch=dict(pi=[64, 64], vf=[64, 64]))"`` or
``"dict(activation_fn=nn.ReLU, net_arch=[64, 64])"``. :func:`parse_policy_kwargs` walks the
expression's syntax tree and accepts only ``dict(...)`` calls with keyword arguments, ``{...}``
dicts, literals (numbers, strings, True/False/None, negative numbers), lists and tuples, and the
activation classes of :data:`ACTIVATIONS` written ``nn.<Name>``; anything else (a call, a name, an
attribute, an operator) is a ValueError naming the offending text. Nothing in the text runs.
"""

from __future__ import annotations

import ast
from typing import Any

__all__ = ["ACTIVATIONS", "parse_policy_kwargs"]

ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "SELU", "GELU", "SiLU", "Sigmoid",
               "Softplus", "Mish", "Identity")


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """The dict that ``text`` spells (see the module docstring); ValueError otherwise."""
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as e:
        raise ValueError(f"policy_kwargs is not a Python expression: {text!r} ({e.msg})") from e
    value = _value(tree.body, text)
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs must be a dict(...) or {{...}}, got {text!r}")
    return value


def _value(node: ast.AST, text: str) -> Any:
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str, bool,
                                                                  type(None))):
        return node.value
    if (isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd))
            and isinstance(node.operand, ast.Constant)
            and isinstance(node.operand.value, (int, float))
            and not isinstance(node.operand.value, bool)):
        v = node.operand.value
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.List):
        return [_value(e, text) for e in node.elts]
    if isinstance(node, ast.Tuple):
        return tuple(_value(e, text) for e in node.elts)
    if isinstance(node, ast.Dict) and None not in node.keys:
        return {_key(k, text): _value(v, text) for k, v in zip(node.keys, node.values,
                                                                strict=True)}
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict"
            and not node.args and all(k.arg is not None for k in node.keywords)):
        return {k.arg: _value(k.value, text) for k in node.keywords}
    if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id == "nn" and node.attr in ACTIVATIONS):
        import torch.nn as nn

        return getattr(nn, node.attr)
    raise ValueError(f"policy_kwargs may hold only dict(...), literals, lists, tuples and "
                     f"nn.<{'|'.join(ACTIVATIONS)}>; refused {_source(node, text)!r} in {text!r}")


def _key(node: ast.AST | None, text: str) -> str:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    raise ValueError(f"policy_kwargs keys must be strings; refused {_source(node, text)!r} "
                     f"in {text!r}")


def _source(node: ast.AST | None, text: str) -> str:
    return (ast.get_source_segment(text.strip(), node) if node is not None else None) or "?"
