"""Package discovery, with the top-level ``models/`` folder installed as ``spa_mj.models``.

All metadata lives in pyproject.toml; this file only adds the one mapping that
pyproject's automatic discovery cannot express (a sub-package whose folder sits
outside the package tree).
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["spa_mj", "spa_mj.*"]) + ["spa_mj.models"],
    package_dir={"spa_mj.models": "models"},
)
