from glob import glob

from setuptools import find_packages, setup

package_name = 'coop_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coop team',
    maintainer_email='team@coop-manipulation.invalid',
    description='Shared parameter file and the case_study runner that starts the graph.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'case_study = coop_ros.console:case_study',
            'coop_sweep = coop_ros.console:coop_sweep',
            'coop_study = coop_ros.console:coop_study',
            'coop_host = coop_ros.console:coop_host',
        ],
    },
)
