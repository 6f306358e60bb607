from glob import glob

from setuptools import find_packages, setup

package_name = 'dsbeam_control'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.json')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    package_data={'dsbeam_control.kinematics': ['data/*.yaml']},
    include_package_data=True,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='dsbeam developers',
    maintainer_email='dsbeam-dev@example.com',
    description='Kinematics library, controller, CAN driver and CLI of the dsbeam arm.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'dsbeam = dsbeam_control.cli.main:main',
            'controller = dsbeam_control.controller.node:main',
            'recorder = dsbeam_control.recording.recorder:main',
            'viewer = dsbeam_control.view.node:main',
            'can_driver = dsbeam_control.can.node:main',
            'can_drives = dsbeam_control.can.drives:main',
        ],
    },
)
