from setuptools import find_packages, setup

package_name = 'ceps_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', ['launch/experiment.launch.py',
                                               'launch/worker.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xcsf-arm developers',
    maintainer_email='xcsf-arm@example.org',
    description='Cross-Entropy Policy Search (ask/tell) and the distributed episode orchestration.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ceps = ceps_node.node:main',
            'search = ceps_node.search_client:main',
        ],
    },
)
