from setuptools import find_packages, setup

package_name = 'xcsf_policy_node'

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
    description='XCSF learning classifier system (rotating Gaussian conditions, RLS linear predictions) and the XCSF policy node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'xcsf_policy = xcsf_policy_node.node:main',
        ],
    },
)
