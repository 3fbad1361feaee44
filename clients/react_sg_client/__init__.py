"""react-sg-client: what robots and planners install to talk to a react-sg service (its own distribution).

Owns the session model (:mod:`~react_sg_client.session`) and the readers of what robots write (session dumps,
REACT reference folders, Spark-DSG graphs: :mod:`~react_sg_client.readers`), the wire contract
(:mod:`~react_sg_client.wire`, zenoh messages and keys) and the HTTP models (:mod:`~react_sg_client.schemas`),
the planner API over both transports (:mod:`~react_sg_client.planner`: the ``Planner`` protocol, HTTP, async and
zenoh planners), map events (:mod:`~react_sg_client.events`) and the robot publisher
(:mod:`~react_sg_client.publisher`). The service imports its models from here, so both sides share one contract.

May import only its light dependencies (numpy, pydantic, httpx, pillow) at module level; ``zenoh`` (extra
``[zenoh]``) and ``spark_dsg`` (extra ``[spark-dsg]``) only inside the functions that need them, through
:mod:`~react_sg_client.extras`. Never imports ``service``, ``graph_store``, ``matcher`` or ``lab``, nor torch,
sqlalchemy, fastapi or pybullet (``tests/clients/test_distribution.py`` checks it).
"""
