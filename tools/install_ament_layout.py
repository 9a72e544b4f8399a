"""Give an editable (pip -e) install of psr_ros the layout `ros2 run` expects.

`ros2 run psr_ros EXE` finds the package prefix in the ament index and executes
`<prefix>/lib/psr_ros/EXE`. Depending on pip's editable route the console scripts land in
`<prefix>/bin` or (honouring setup.cfg's script_dir) in `<prefix>/lib/psr_ros`; link each into
the other place, and register the package (marker, package.xml, config and launch folders)
under share/. Links point back into the source tree, so edits to config/ need no reinstall.
"""

from __future__ import annotations

import sys
from importlib.metadata import distribution
from pathlib import Path

PACKAGE = 'psr_ros'


def replace_with_link(link: Path, target: Path) -> None:
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(target)


def main() -> int:
    prefix = Path(sys.prefix)
    source = Path(__file__).resolve().parent.parent
    entry_points = distribution(PACKAGE).entry_points
    scripts = [ep.name for ep in entry_points if ep.group == 'console_scripts']
    if not scripts:
        print(f'{PACKAGE} has no console scripts; is it installed in {prefix}?', file=sys.stderr)
        return 1
    lib_dir = prefix / 'lib' / PACKAGE
    for stale in lib_dir.glob('*') if lib_dir.is_dir() else ():
        if stale.is_symlink() and stale.name not in scripts:
            stale.unlink()
    for name in scripts:
        # pip's legacy `setup.py develop` route honours setup.cfg's script_dir and puts the
        # script in lib/psr_ros; the PEP 660 route puts it in bin. Link whichever is missing,
        # so both `ros2 run` and the venv's bin find every executable.
        in_lib, in_bin = lib_dir / name, prefix / 'bin' / name
        lib_real = in_lib.is_file() and not in_lib.is_symlink()
        bin_real = in_bin.is_file() and not in_bin.is_symlink()
        if lib_real:
            replace_with_link(in_bin, in_lib)
        elif bin_real:
            replace_with_link(in_lib, in_bin)
        else:
            print(f'{PACKAGE}: console script {name} is neither in {lib_dir} nor in '
                  f'{in_bin.parent}; reinstall with `make clean setup`', file=sys.stderr)
            return 1
    share = prefix / 'share'
    marker = share / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()
    for item in ('package.xml', 'config', 'launch'):
        replace_with_link(share / PACKAGE / item, source / item)
    print(f'{PACKAGE}: {len(scripts)} executables in {lib_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
