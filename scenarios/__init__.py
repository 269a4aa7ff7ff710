"""The bundled scenario files (TOML), installed as package data of ``mpcbench.scenarios``."""
