"""ACT, EPACT-L and EPACT-EE visuomotor policies: configs, model, data, training, policy, evaluation.

See ``learned/epact/README.md``. Entry points: ``python -m learned.epact.train``,
``python -m learned.epact.eval``, ``python -m learned.epact.dataset`` and
:class:`learned.epact.policy.EpactPolicy`.
"""
