"""The ``navpose`` commands, one module each: ``main`` (dispatch, ``plugins``), ``lightning`` (``fit``,
``validate``, ``test``), ``predict``, ``demo``, ``score``, ``data``; ``common`` holds what they share.

Commands import the library (registry, policies, data, report); nothing in the library imports a command.
"""
