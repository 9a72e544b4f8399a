"""Where installed things are: package prefixes, executables and shared files.

Lookups go through the ament index exactly as `ros2 run` does. A pip environment built by
`make setup` is itself an ament prefix, so it is searched too when AMENT_PREFIX_PATH does not
name it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from psr_ros.errors import InputError

PACKAGE = 'psr_ros'


def ament_prefixes() -> list[Path]:
    """Prefixes to search: AMENT_PREFIX_PATH, then this interpreter's environment."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def package_prefix(package: str) -> Path:
    """The prefix whose ament index registers `package`.

    Raises:
        InputError: if no prefix registers it.
    """
    for prefix in ament_prefixes():
        if (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package).exists():
            return prefix
    searched = ', '.join(str(p) for p in ament_prefixes())
    raise InputError(
        f'package {package!r} is not in the ament index of {searched}; run `make setup` or '
        f'source the colcon install (install/setup.bash)')


def executable_path(package: str, executable: str) -> Path:
    """`<prefix>/lib/<package>/<executable>`, as `ros2 run` resolves it."""
    path = package_prefix(package) / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        available = sorted(p.name for p in path.parent.glob('*')) if path.parent.is_dir() else []
        raise InputError(
            f'{package} has no executable {executable!r} in {path.parent}; '
            f'available: {", ".join(available) or "none"}')
    return path


def share_directory(package: str = PACKAGE) -> Path:
    """`<prefix>/share/<package>`; falls back to the source tree for psr_ros."""
    try:
        return package_prefix(package) / 'share' / package
    except InputError:
        if package == PACKAGE:
            return Path(__file__).resolve().parent.parent
        raise


def config_directory() -> Path:
    """The package's config folder (rigs, models, graphs, params)."""
    return share_directory(PACKAGE) / 'config'


def confined_output(root: str | os.PathLike[str], requested: str, default_name: str, *,
                    field: str, suffixes: tuple[str, ...], overwrite: bool = False) -> Path:
    """Where a service may write a file it was asked for: inside `root`, never elsewhere.

    Nothing is created here: the caller makes the folders only when it writes, after the
    whole request was validated.

    Args:
        root: The node's report folder; a relative `requested` is taken relative to it.
        requested: The path the request names ('' = `default_name` in `root`).
        default_name: File name to use when the request names none.
        field: Request field, for the messages.
        suffixes: Accepted file suffixes, e.g. ('.yaml', '.yml').
        overwrite: Whether an existing file may be replaced.

    Raises:
        InputError: If the path leaves `root` (through .., a symlink or an absolute path),
            has another suffix, or names an existing file without `overwrite`.
    """
    base = Path(root).resolve()
    target = (base / (requested or default_name)).resolve()
    if not target.is_relative_to(base):
        raise InputError(f'{field} {requested!r} resolves to {target}, outside the report '
                         f'folder {base}: give a path inside it (relative paths are taken '
                         'from it)')
    if target.suffix not in suffixes:
        raise InputError(f'{field} {requested or default_name!r} must end in '
                         f'{" or ".join(suffixes)}')
    if target.exists() and not overwrite:
        raise InputError(f'{field} {target} exists: choose another name, or set overwrite to '
                         'replace it')
    return target
