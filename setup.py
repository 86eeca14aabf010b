"""ament_python / setuptools build for satphase (colcon on a ROS 2 Jazzy install, or pip)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'satphase'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, PACKAGE + '.*']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='satphase developers',
    maintainer_email='satphase@example.com',
    description='Attitude prediction and generalized Montgomery phase for self-deforming spacecraft.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'satphase = satphase.cli:main',
            'attitude_predictor = satphase.nodes.attitude_predictor:main',
            'telemetry_simulator = satphase.nodes.telemetry_simulator:main',
        ],
    },
)
