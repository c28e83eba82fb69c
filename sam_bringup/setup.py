from setuptools import find_packages, setup

package_name = 'sam_bringup'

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
    description='SAM system layer: the whole loop in one process, the graph of processes, the scenarios, the soak, '
                'the demo and the simulated sample bags.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': [
        'sam-demo = sam_bringup.demo:main',
        'sam-graph = sam_bringup.graph:main',
        'sam-soak = sam_bringup.soak:main',
        'sam-fault-soak = sam_bringup.fault_soak:main',
        'sam-sim-samples = sam_bringup.sim_samples:main',
    ]},
)
