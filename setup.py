"""Packaging beyond pyproject.toml: the repository's ``conf/`` ships as the package ``bag_conf``.

Hydra finds the configs as ``pkg://bag_conf`` (bagdata/cli/app.py), so an installed wheel runs every
console command from any directory, while ``conf/`` stays where a user edits it. (pyproject.toml cannot
both discover packages and map one to another folder, hence these few lines.)
"""

from setuptools import find_namespace_packages, setup

setup(
    packages=find_namespace_packages(include=["bagdata*", "bagtrain*"]) + ["bag_conf"],
    package_dir={"bag_conf": "conf"},
    package_data={"bag_conf": ["*.yaml", "**/*.yaml"], "": ["*.yaml"]},
)
