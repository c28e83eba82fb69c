from setuptools import find_packages, setup

package_name = 'sam_bags'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools', 'numpy', 'pyyaml', 'mcap', 'mcap-ros2-support', 'rosbags', 'matplotlib',
                      'tqdm'],
    zip_safe=True,
    maintainer='SAM maintainers',
    maintainer_email='maintainers@sam-robotics.org',
    description='SAM bag tools: rosbag2-layout MCAP recorder, player and post-hoc forward-kinematics analysis.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': [
        'sam-record = sam_bags.cli.record:main',
        'sam-replay = sam_bags.cli.replay:main',
        'sam-analyze = sam_bags.cli.analyze:main',
    ]},
)
