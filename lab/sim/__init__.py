"""Simulated robot: pybullet replicas of the paper's scenes, rendered like a real robot's mapping session.

``scenes`` describes what stands where in each session (the four replicas of the paper's Table I and a seeded
generator), ``library`` the furniture types, ``robot`` walks a path and renders RGB and instance masks with
pybullet's CPU renderer into a :class:`react_sg_client.session.SessionData`, ``ground_truth`` says which node of one
session is which physical object of another, ``output`` writes and caches everything on disk, ``cli`` is
``react-sg simulate``. pybullet is imported lazily, only by the renderer.
"""
