from setuptools import find_packages, setup

package_name = 'arm_sim_node'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['fastdds_profile.xml', 'fastdds_udp_profile.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='xcsf-arm developers',
    maintainer_email='xcsf-arm@example.org',
    description='The simulated two-joint, six-muscle arm of Marin et al. (2011) and its batched episode runner.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'arm_sim = arm_sim_node.node:main',
        ],
    },
)
