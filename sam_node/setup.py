from setuptools import find_packages, setup

package_name = 'sam_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SAM maintainers',
    maintainer_email='maintainers@sam-robotics.org',
    description="The toolkit every SAM node's entry point shares: CLI, signals, parameters, real-time, wire, sent counts, test helpers.",
    license='Apache-2.0',
    extras_require={'test': ['pytest', 'hypothesis']},
    entry_points={'console_scripts': []},
)
