from setuptools import find_packages, setup

package_name = 'coop_ik'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coop team',
    maintainer_email='team@coop-manipulation.invalid',
    description='Closed-loop inverse kinematics on absolute and relative variables; ik_node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ik_node = coop_ros.console:ik_node'
        ],
    },
)
