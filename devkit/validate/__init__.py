"""Consistency checks of a dataset on disk: tables, links, chains, files, geometry, splits.

Works on the raw JSON tables (plus one load through ``nuscenes-devkit``) so that it can describe a
broken dataset that :class:`devkit.dataset.CoUAVs` would refuse. Modules, in data-flow order:

- :mod:`.tables`: locating the version folder, the schema (fields, references), loading;
- :mod:`.values`: pure checks of single values and prev/next chains;
- :mod:`.records`: checks of the table records, alone and across tables;
- :mod:`.files`: checks of the referenced pictures (progress through a callback);
- :mod:`.projection`: every box is seen by some camera;
- :mod:`.report`: the check registry, root-cause skipping and :func:`validate`.
"""

from devkit.validate.files import Progress
from devkit.validate.report import CHECKS, Report, validate
from devkit.validate.tables import TABLES
from devkit.version_folder import find_version_dir

__all__ = ["CHECKS", "TABLES", "Progress", "Report", "find_version_dir", "validate"]
