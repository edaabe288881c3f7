"""Build hook: ship config/ and dbc/ inside the wheel as driveline_rt/data/{config,dbc}.

config/ and dbc/ stay at the repository's top level as the single source; this copies them
into the build tree when a wheel is built, so an installed driveline-rt finds its default
service config, DBC, vehicle files, scenarios and gain tables (params.default_config_dir), and
service.toml's relative path ../dbc/driveline_rt.dbc resolves there as it does in the repo.
Everything else is declared in pyproject.toml.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
#: (repository folder, file patterns) copied to driveline_rt/data/<folder>.
PACKAGE_DATA = (("config", ("*.toml", "*.json", "scenarios/*.toml")),
                ("dbc", ("*.dbc",)))


class BuildPyWithData(build_py):
    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads config/ and dbc/ in place
            return
        target = Path(self.build_lib) / "driveline_rt" / "data"
        for folder, patterns in PACKAGE_DATA:
            for pattern in patterns:
                for src in sorted((ROOT / folder).glob(pattern)):
                    dst = target / folder / src.relative_to(ROOT / folder)
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(src, dst)


setup(cmdclass={"build_py": BuildPyWithData})
