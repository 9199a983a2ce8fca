"""Evaluation harness, the paper's experiments, reports and the command line.

`comparisons` is the only package that imports both `classical` and `sedc`.
"""

from .harness import Comparison, MethodResult, RunStore, check_out, compare, run_method, summarize
from .plots import plot_plan

__all__ = ["Comparison", "MethodResult", "RunStore", "check_out", "compare", "plot_plan", "run_method", "summarize"]
