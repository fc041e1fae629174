from setuptools import find_packages, setup

package_name = 'qops_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xcsf-arm developers',
    maintainer_email='xcsf-arm@example.org',
    description='QOPS: batched iLQG planner and feedback controller for the arm, and the demonstrations.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'qops = qops_node.node:main',
        ],
    },
)
