"""The suite's process set-up, made before any test module is imported.

Importing :mod:`bhr6p_jax` sets nothing process-wide, and the test modules import the
controllers, which start JAX's backends: the CPU scheduler flag (without which the closed loop
can stall for good on a machine with few cores) and the compilation cache must be in place
first.  Every pytest-xdist worker imports this file too, and the command-line processes the
tests start inherit ``XLA_FLAGS`` from here (and set themselves up in ``bhr6p_jax.cli.main``).
"""
from bhr6p_jax import runtime

runtime.configure_process()


# Test files whose compiles (or walks) take longest, in the order the two pytest-xdist workers
# should start them (``--dist loadfile --no-loadscope-reorder`` hands out whole files in the
# order of the collected items): the longest first, so that the small files even out the two
# workers' ends instead of one long file running alone at the end.  Some of them also compile
# programs that a later file loads from the persistent compilation cache: the report's tiny sweep
# (tests/test_sweep.py) and its position rollout (tests/test_sim.py's CLI test), the sharding
# file's 2-world sweep chunk (process 0 of tests/test_distributed.py).  Every other file follows
# in its collected order.
LONGEST_FIRST = (
    "test_report.py",
    "test_tune_table2.py",
    "test_tune.py",
    "test_ladder.py",
    "test_sharding.py",
    "test_sim.py",
    "test_distributed.py",
    "test_sweep.py",
    "test_randomize.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order stays
