"""spa_mj: a physics-engine-backed validation testbed for the single-parameter
adaptive (SPA) RBF controller of Yang and Liu (IEEE/CAA J. Autom. Sinica, 2018)
on a coupled motor drive.

The math (:mod:`~spa_mj.model.plant`, :mod:`~spa_mj.model.surface`, :mod:`~spa_mj.model.rbf`,
:mod:`~spa_mj.controllers`) imports no engine; :mod:`~spa_mj.engines` runs the
same controller object on SciPy (``analytic``) and on MuJoCo (``mujoco``).
"""

__version__ = "0.1.0"
