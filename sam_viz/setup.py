from glob import glob

from setuptools import find_packages, setup

package_name = 'sam_viz'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/layouts', glob('layouts/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SAM maintainers',
    maintainer_email='maintainers@sam-robotics.org',
    description='SAM seen from a viewer: its frames on tf from the measured state and its model on '
                'robot_description (the robot_state_publisher role); a live Foxglove view (sam-foxglove).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': [
        'sam-state-publisher = sam_viz.state_publisher:main',
        'sam-foxglove = sam_viz.foxglove_view:main',
        'sam-foxglove-bag = sam_viz.foxglove_bag:main',
    ]},
)
