"""The shipped family policies (one checkpoint per family and their manifest), installed read-only as ``mpcbench.policies``."""
