from setuptools import find_packages, setup

package_name = 'coop_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='coop team',
    maintainer_email='team@coop-manipulation.invalid',
    description='The rclpy side shared by the nodes: parameters, topics and QoS, node main, diagnostics, polled subscriptions.',
    license='Apache-2.0',
)
