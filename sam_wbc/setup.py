from glob import glob

from setuptools import find_packages, setup

package_name = 'sam_wbc'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SAM maintainers',
    maintainer_email='maintainers@sam-robotics.org',
    description='SAM hierarchical impedance-based whole-body controller, teleoperation (sensor_msgs/Joy) and preprogrammed trajectories.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': [
        'sam-wbc = sam_wbc.wbc_node:main',
        'sam-teleop = sam_wbc.teleop_node:main',
        'sam-joy = sam_wbc.joy_node:main',
        'sam-trajectory = sam_wbc.trajectory_node:main',
    ]},
)
