from glob import glob

from setuptools import find_packages, setup

package_name = 'dsbeam_sim_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/scenes', glob('scenes/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dsbeam developers',
    maintainer_email='dsbeam-dev@example.com',
    description='Kinematic simulator node of the dsbeam arm.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'sim_node = dsbeam_sim_node.sim_node:main',
            'sim_arm = dsbeam_sim_node.sim_node:main_arm',
        ],
    },
)
