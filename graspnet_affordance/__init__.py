"""graspnet_affordance: learn grasp affordances by watching demonstrations.

Layers, imports only going downward: ``cli``/``tasks`` -> ``data`` ->
``vision`` -> ``matching`` -> ``categorize`` -> ``mixtures`` -> ``geometry``.
``geometry``, ``mixtures`` and ``matching`` are pure torch.
"""

__version__ = "0.1.0"
