"""Print exact pins of every pip-installed distribution in this interpreter's environment.

The ROS 2 wheels carry egg-info metadata of their inner packages (rclpy, std_msgs, ...);
those are not installable distributions and are left out, as is psr_ros itself.
"""

from __future__ import annotations

from importlib.metadata import distributions

SKIP = {'psr-ros', 'pip'}

print('# Exact pins of every distribution in the psr_ros environment (ROS 2 Jazzy wheels).')
print('# Regenerate with `make lock` after editing requirements/direct.in.')
pins = set()
for dist in distributions():
    path = str(getattr(dist, '_path', ''))
    name = dist.metadata['Name']
    if path.endswith('.dist-info') and name.lower().replace('_', '-') not in SKIP:
        pins.add(f'{name}=={dist.version}')
for pin in sorted(pins, key=str.lower):
    print(pin)
