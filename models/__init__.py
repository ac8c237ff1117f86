"""The MJCF models of spa_mj, installed as the resource package ``spa_mj.models``.

This folder stays at the top level of the repository; ``setup.py`` maps it to
``spa_mj.models`` so that a wheel carries ``cmd.xml`` and the code finds it with
``importlib.resources`` (:func:`spa_mj.engines.mujoco.model.model_text`), from a
checkout, an editable install or an installed wheel alike.
"""
