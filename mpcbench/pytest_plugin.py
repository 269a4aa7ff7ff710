"""pytest plugin of mpcbench (entry point ``pytest11``): the ``mpcbench_check`` fixture."""
