"""The ROS 2 nodes: thin rclpy layers over the core (simulator, teacher, learner, recorder,
Foxglove view).

What they share, one module per purpose: ``messages`` (the lock-step layouts, encoders and
validating decoders), ``wire`` (those messages serialized by hand, and the compiled lanes'
direct calls), ``reports`` (the JSON messages and result files), ``qos`` (the topics' QoS
profiles), ``params`` (typed parameters and ``--help``), ``cpus`` (thread pinning),
``runtime`` (the Jazzy ``main``, spinning, waits, bad-input logging) and ``markers`` (the map
frame of RViz/Foxglove markers). The lock step of the simulator, the learner and the teacher is
in ``sim_session``, ``learner_session`` and ``teacher_session``, without rclpy, which the nodes
feed and whose answers they publish; what the recorder decides is in ``recorder_session``.
Each node's parameters are declared from one list, ``<node>_params`` (also its ``--help``), and
each node module has a Jazzy-style ``main``.
"""
