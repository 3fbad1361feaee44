"""The lab: the pybullet simulator, generated scene families with ground truth, and the paper-style evaluation.

It may import ``matcher``, ``react_sg_client`` and ``graph_store``-free parts of the project; ``service`` never
imports it (``react-sg simulate``, ``evaluate`` and ``train`` load it lazily). The exception is :mod:`lab.fleet`,
the harness the tests and benchmarks share (a real service process, robots and planners), which drives
``graph_store`` and ``service`` from outside.
"""
