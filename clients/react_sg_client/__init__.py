"""What users install on robots and planners: wire schemas, planner client, robot publisher, simulated robot.

Never imports ``service`` or ``graph_store``.
"""
