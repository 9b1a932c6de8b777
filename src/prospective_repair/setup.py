"""ament_python package definition: executables go to lib/prospective_repair for ``ros2 run``."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'prospective_repair'
HERE = os.path.dirname(os.path.abspath(__file__))


def config_files():
    """The repository's config/ tree, installed under share/<pkg>/config."""
    root = os.path.relpath(os.path.join(HERE, '..', '..', 'config'), HERE)
    out = {}
    for path in glob(os.path.join(root, '**', '*'), recursive=True):
        if os.path.isfile(path):
            sub = os.path.relpath(os.path.dirname(path), root)
            dest = os.path.normpath(os.path.join('share', PACKAGE, 'config', sub))
            out.setdefault(dest, []).append(path)
    return sorted(out.items())


CONSOLE_SCRIPTS = [
    'prospective-experiment = prospective_repair.cli.experiment:main',
    'prospective-figures = prospective_repair.cli.figures:main',
    'prospective-bench = prospective_repair.cli.bench:main',
    'gridworld_sim = prospective_repair.nodes.gridworld_sim:main',
    'teacher = prospective_repair.nodes.teacher:main',
    'learner = prospective_repair.nodes.learner:main',
    'send_command = prospective_repair.cli.send_command:main',
    'bench_ros = prospective_repair.cli.bench_ros:main',
    'recorder = prospective_repair.nodes.recorder:main',
    'foxglove_view = prospective_repair.nodes.foxglove_view:main',
    'bag_player = prospective_repair.bag.player:main',
    'prospective-analyze = prospective_repair.bag.analyze:main',
    'prospective-worlds = prospective_repair.cli.worlds:main',
    'prospective-sweep = prospective_repair.cli.sweep:main',
    'prospective-sweep-report = prospective_repair.cli.sweep_report:main',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        *config_files(),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='prospective_repair maintainers',
    maintainer_email='maintainers@prospective-repair.invalid',
    description='Prospective repair of robot behaviour on ROS 2 (Ou and Grupen).',
    license='Apache-2.0',
    entry_points={'console_scripts': CONSOLE_SCRIPTS},
)
