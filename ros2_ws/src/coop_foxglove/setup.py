from glob import glob

from setuptools import find_packages, setup

package_name = 'coop_foxglove'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/layouts', glob('layouts/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coop team',
    maintainer_email='team@coop-manipulation.invalid',
    description='Live Foxglove bridge of the cooperative graph (Foxglove SDK) and its layout.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'foxglove_bridge = coop_ros.console:foxglove_bridge'
        ],
    },
)
