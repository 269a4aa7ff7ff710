"""The committed optimum cache (one JSON result per scenario and solver setting), installed read-only as ``mpcbench.optimum_cache``."""
