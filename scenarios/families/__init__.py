"""The generated family cells that ship with the suite (TOML), installed as ``mpcbench.scenarios.families``."""
