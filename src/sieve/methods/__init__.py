"""Selection methods (SIEVE and the baselines) behind one interface."""

from sieve.methods.base import (
    MethodResult,
    SelectionInput,
    SelectionMethod,
    available_methods,
    make_method,
    register_method,
)

__all__ = [
    "MethodResult",
    "SelectionInput",
    "SelectionMethod",
    "available_methods",
    "make_method",
    "register_method",
]
