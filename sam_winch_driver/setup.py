from setuptools import find_packages, setup

package_name = 'sam_winch_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'README.md']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SAM maintainers',
    maintainer_email='maintainers@sam-robotics.org',
    description='CANopen master (CiA 301/402) for SAM\'s three Maxon EPOS4 winch drives, and a loopback CAN hub.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': [
        'sam-winch-driver = sam_winch_driver.node:main',
        'sam-can-hub = sam_winch_driver.can_hub:main',
        'sam-winch-commission = sam_winch_driver.commission_cli:main',
    ]},
)
