"""The xcsf_policy node in an in-process executor and as its own process."""
from __future__ import annotations

import json

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64, MultiArrayDimension, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from arm_sim_node.episodes import run_episodes
from arm_sim_node.generation import Generation
from arm_sim_node.task import targets_from_xy
from qops_node.dataset import Dataset, save as save_dataset
from tests.support import SpunContext, call_service, wait_for
from xcsf_policy_node import population_file
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.merged_runs import merge
from xcsf_policy_node.policy import XCSFPolicy, normalise_states
from xcsf_policy_node.run_selection import closed_loop_J, validation_targets, workspace_targets
from xcsf_policy_node.support import Support
from xcsf_policy_node.xcsf import XCSF

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


def small_dataset(path, horizon=40):
    """Two recorded episodes of a fixed open-loop policy, as a QOPS dataset file."""
    tg = targets_from_xy([[0.0, 0.45], [0.1, 0.4]])
    pol = lambda s, e: np.tile([0.2, 0.05, 0.15, 0.05, 0.1, 0.05], (len(s), 1)) * (1 + 0.1 * e[:, None])  # noqa
    r = run_episodes(pol, tg.q, seed=0, horizon=horizon, record=True)
    ds = Dataset.from_padded(r.states[:, :horizon], r.actions, r.steps, tg.q, tg.xy, r.J,
                             r.reached, r.final_distance, {'created_by': 'xcsf_policy test'})
    return save_dataset(path, ds), ds


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp('xcsf_node')
    dpath, ds = small_dataset(d / 'demos.npz')
    m = XCSF(6, 6, XCSFConfig(max_size=200)).fit(normalise_states(ds.states), ds.actions,
                                                  iterations=2000, rng=0)
    return {'dataset': str(dpath), 'population': str(population_file.save(m, d / 'pop.npz')),
            'model': m, 'ds': ds, 'dir': d}


class Client(Node):
    def __init__(self, ctx):
        super().__init__('xcsf_test_client', context=ctx)
        self.cmds, self.batch, self.progress, self.ready = [], [], [], []
        self.pub_goal = self.create_publisher(PointStamped, 'arm/goal', LATCHED)
        self.pub_js = self.create_publisher(JointState, 'arm/joint_states', 10)
        self.pub_bs = self.create_publisher(Float64MultiArray, 'arm/batch/states', 10)
        self.pub_gen = self.create_publisher(Float64MultiArray, '/ceps/generation', LATCHED)
        self.create_subscription(Float64MultiArray, 'arm/muscle_activation',
                                 lambda m: self.cmds.append(np.array(m.data)), 10)
        self.create_subscription(Float64MultiArray, 'arm/batch/muscle_activation',
                                 lambda m: self.batch.append(bp.from_msg(m, bp.COMMAND_FIELDS).copy()), 10)
        self.create_subscription(String, 'xcsf_policy/progress',
                                 lambda m: self.progress.append(json.loads(m.data)), 10)
        self.create_subscription(Int64, 'xcsf_policy/generation_ready',
                                 lambda m: self.ready.append(m.data), LATCHED)
        self.srv = {n: self.create_client(Trigger, f'xcsf_policy/{n}')
                    for n in ('train', 'learn', 'save', 'load', 'info')}
        self.srv['active'] = self.create_client(SetBool, 'xcsf_policy/active')

    def call(self, name, req=None, timeout=20.0, idempotent=True):
        return call_service(self.srv[name], req, timeout, idempotent=idempotent)

    def info(self) -> dict:
        return json.loads(self.call('info').message)

    def send_batch(self, table):
        self.pub_bs.publish(bp.to_msg(Float64MultiArray, table))


class Ros(SpunContext):
    """The policy node (and test clients) in one SpunContext (tests.support)."""

    def policy_node(self, **params):
        from xcsf_policy_node.node import XCSFPolicyNode
        return self.add(XCSFPolicyNode(context=self.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()]))


@pytest.fixture
def ros():
    r = Ros()
    yield r
    r.close()


def batch_table(rng, ids, q):
    n = len(ids)
    x = np.column_stack([rng.uniform(0, 1.5, (n, 2)), rng.normal(0, 2, (n, 2))])
    return np.column_stack([ids, np.zeros(n), q[np.arange(n) % len(q)], x])


def test_inprocess_controller_batch_and_bad_input(ros, files):
    node = ros.policy_node(population_file=files['population'])
    cl = ros.add(Client(ros.ctx))
    assert wait_for(lambda: cl.pub_bs.get_subscription_count() > 0, 10)
    rng = np.random.default_rng(0)
    tab = batch_table(rng, np.arange(5), files['ds'].target_q)
    cl.send_batch(tab)
    assert wait_for(lambda: len(cl.batch) == 1, 10)
    expect = XCSFPolicy(files['model']).actions(tab[:, 2:8])
    np.testing.assert_allclose(cl.batch[0][:, 2:], expect, atol=1e-12)
    np.testing.assert_array_equal(cl.batch[0][:, :2], tab[:, :2])
    # a batch table of the wrong shape: rejected, counted, and the node keeps answering
    bad = Float64MultiArray()
    bad.layout.dim = [MultiArrayDimension(label='episode', size=2, stride=6),
                      MultiArrayDimension(label='field', size=3, stride=3)]
    bad.data = [0.0] * 6
    cl.pub_bs.publish(bad)
    assert wait_for(lambda: cl.info()['rejected_batches'] == 1, 10)
    cl.send_batch(tab)
    assert wait_for(lambda: len(cl.batch) == 2, 10)
    # single arm: goal + joint state -> one command equal to the policy's
    xy = files['ds'].target_xy[0]
    g = PointStamped()
    g.point.x, g.point.y = float(xy[0]), float(xy[1])
    cl.pub_goal.publish(g)
    assert wait_for(lambda: node.q_goal is not None, 10)
    js = JointState(name=['shoulder', 'elbow'], position=[0.5, 0.59], velocity=[0.0, 0.0])
    cl.pub_js.publish(js)
    assert wait_for(lambda: len(cl.cmds) == 1, 10)
    s = np.concatenate([node.q_goal, [0.5, 0.59, 0.0, 0.0]])[None]
    np.testing.assert_allclose(cl.cmds[0], XCSFPolicy(files['model']).actions(s)[0], atol=1e-12)
    cl.pub_js.publish(JointState(position=[0.5], velocity=[0.0]))      # malformed state
    assert wait_for(lambda: cl.info()['rejected_states'] == 1, 10)
    # inactive: no commands
    assert cl.call('active', SetBool.Request(data=False)).success
    cl.pub_js.publish(js)
    cl.send_batch(tab)
    assert not wait_for(lambda: len(cl.cmds) > 1 or len(cl.batch) > 2, 1.0)
    info = cl.info()
    assert info['population']['size'] == files['model'].pop.size and not info['active']
    assert node.set_parameters([Parameter('train_beta', value=2.0)])[0].successful is False


def test_inprocess_generation_variants(ros, files):
    ros.policy_node(population_file=files['population'], use_generation=True)
    cl = ros.add(Client(ros.ctx))
    m = files['model']
    wrong = Generation(3, 2, np.array([1, 2]), np.zeros(m.n_theta + 42), 0.1)
    cl.pub_gen.publish(wrong.to_msg(Float64MultiArray))
    assert wait_for(lambda: cl.info()['rejected_generations'] == 1, 10)
    gen = Generation(4, 2, np.array([5, -1, 7]), m.get_theta(), 0.05)
    cl.pub_gen.publish(gen.to_msg(Float64MultiArray))
    assert wait_for(lambda: cl.ready == [4], 10)
    rng = np.random.default_rng(1)
    ids = np.array([0, 1, 2, 3, 4, 5])        # variants 0, 0, 1, 1, 2, 2
    tab = batch_table(rng, ids, files['ds'].target_q)
    cl.send_batch(tab)
    assert wait_for(lambda: len(cl.batch) == 1, 10)
    v = ids // 2
    expect = np.clip(m.predict_variants(normalise_states(tab[:, 2:8]), v, gen.thetas(np.arange(gen.N))), 0, 1)
    np.testing.assert_allclose(cl.batch[0][:, 2:], expect, atol=1e-12)
    cl.send_batch(batch_table(rng, np.array([6]), files['ds'].target_q))   # variant 3 >= N
    assert wait_for(lambda: cl.info()['rejected_batches'] == 1, 10)


def test_inprocess_services_train_save_load(ros, files):
    out = files['dir'] / 'trained.npz'
    ros.policy_node(dataset_file=files['dataset'], population_file=str(out),
                    train_iterations=3000, train_max_size=150, progress_every=1000)
    cl = ros.add(Client(ros.ctx))
    r = cl.call('save')
    assert not r.success and 'no population' in r.message          # nothing trained yet
    r = cl.call('train', idempotent=False)
    assert r.success, r.message
    assert json.loads(r.message)['iterations'] == 3000
    assert wait_for(lambda: any(p.get('done') for p in cl.progress), 60), cl.progress
    its = [p['iteration'] for p in cl.progress if 'iteration' in p]
    assert its == [1000, 2000, 3000]
    r = cl.call('save')
    assert r.success and out.is_file(), r.message
    assert cl.call('load').success
    info = cl.info()
    assert info['population']['iterations'] == 3000 and info['population']['micro'] <= 150


def test_inprocess_learn_continues_the_population_on_the_aggregate(ros, files):
    """~/learn: the installed population learns more on demonstrations + labelled states,
    as continued() does in process (same seed, same population); bad input refused."""
    from qops_node.labels import load_labels, save_labels
    from xcsf_policy_node.continued import continued
    rng = np.random.default_rng(0)
    S = np.column_stack([np.full((30, 2), [1.2, 1.4]), rng.uniform(0.2, 1.5, (30, 2)),
                         rng.normal(0, 2, (30, 2))])
    lab = save_labels(files['dir'] / 'labels.npz', S, rng.uniform(0, 1, (30, 6)))
    node = ros.policy_node(dataset_file=files['dataset'], labels_file=str(lab),
                           learn_iterations=2000, learn_seed=5, progress_every=1000)
    cl = ros.add(Client(ros.ctx))
    r = cl.call('learn', idempotent=False)
    assert not r.success and 'no population' in r.message
    assert not node.set_parameters([Parameter('learn_iterations', value=0)])[0].successful
    node.set_parameters([Parameter('population_file', value=files['population'])])
    assert cl.call('load').success
    r = cl.call('learn', idempotent=False)
    assert r.success, r.message
    info = json.loads(r.message)
    assert (info['samples'], info['iterations'], info['from_iteration']) == \
        (files['ds'].n_steps + 30, 2000, 2000)
    assert wait_for(lambda: any(p.get('done') for p in cl.progress), 60), cl.progress
    assert cl.info()['population']['iterations'] == 4000
    X = normalise_states(np.concatenate([files['ds'].states, S]))
    Y = np.concatenate([files['ds'].actions, load_labels(lab)[1]])
    ref = continued(files['model'], X, Y, 2000, 5)
    np.testing.assert_array_equal(node.model.get_theta(), ref.get_theta())
    assert files['model'].pop.time == 2000                      # the original is untouched
    node.set_parameters([Parameter('labels_file', value=str(files['dir'] / 'missing.npz'))])
    r = cl.call('learn', idempotent=False)
    assert not r.success and 'missing.npz' in r.message


def test_inprocess_train_merges_runs(ros, files):
    """train_runs 2: seeds train_seed and train_seed + 1 learned and merged (merged_runs)."""
    node = ros.policy_node(dataset_file=files['dataset'], train_iterations=2000,
                           train_max_size=100, progress_every=1000, train_seed=4, train_runs=2)
    cl = ros.add(Client(ros.ctx))
    r = cl.call('train', idempotent=False)
    assert r.success and json.loads(r.message)['runs'] == 2, r.message
    assert wait_for(lambda: any(p.get('done') for p in cl.progress), 60), cl.progress
    runs = sorted((p['run'], p['iteration']) for p in cl.progress if 'iteration' in p)
    assert runs == [(1, 1000), (1, 2000), (2, 1000), (2, 2000)]
    ds = files['ds']
    ref = merge([XCSF(6, 6, node.model.config.replace(max_size=100)).fit(
        normalise_states(ds.states), ds.actions, iterations=2000, rng=s) for s in (4, 5)])
    np.testing.assert_array_equal(node.model.pop.view('W'), ref.pop.view('W'))
    assert cl.info()['population']['size'] == ref.pop.size
    assert node.set_parameters([Parameter('train_runs', value=0)])[0].successful is False


def test_inprocess_train_selects_runs(ros, files):
    """train_candidates 3, train_runs 2: three runs learned, the merge of at most two kept by
    their closed-loop J on validation targets (run_selection), progress for each score."""
    node = ros.policy_node(dataset_file=files['dataset'], train_iterations=1000,
                           train_max_size=60, progress_every=1000, train_seed=4, train_runs=2,
                           train_candidates=3, select_targets=3, select_draws=1, select_seed=2)
    cl = ros.add(Client(ros.ctx))
    r = cl.call('train', idempotent=False)
    assert r.success and json.loads(r.message)['keep'] == 2, r.message
    assert wait_for(lambda: any(p.get('done') for p in cl.progress), 120), cl.progress
    done = cl.progress[-1]
    scored = [tuple(p['seeds']) for p in cl.progress if p.get('selecting')]
    assert {(4,), (5,), (6,)} <= set(scored) and len(scored) == done['scores']
    kept = done['kept_seeds']
    assert done['candidates'] == 3 and 1 <= len(kept) <= 2 and set(kept) <= {4, 5, 6}
    ds = files['ds']
    fit = lambda s: XCSF(6, 6, node.model.config.replace(max_size=60)).fit(  # noqa: E731
        normalise_states(ds.states), ds.actions, iterations=1000, rng=s)
    ref = merge([fit(s) for s in kept]) if len(kept) > 1 else fit(kept[0])
    np.testing.assert_array_equal(node.model.pop.view('W'), ref.pop.view('W'))
    q = validation_targets(ds.target_xy, 3, seed=2)
    assert done['selection_J'] == closed_loop_J(ref, q, draws=1, seed=2, noise_std=0.02)
    assert node.set_parameters([Parameter('select_draws', value=0)])[0].successful is False


def test_inprocess_train_chooses_the_support_radius(ros, files, tmp_path):
    """support_radii [0, 0.1, 0.3]: each scored on workspace targets, the best kept with the
    population (and in its file); a bad radius list is refused."""
    node = ros.policy_node(dataset_file=files['dataset'], train_iterations=1000,
                           train_max_size=60, progress_every=1000, train_seed=3,
                           support_radii=[0.0, 0.1, 0.3], support_targets=4, select_seed=2)
    cl = ros.add(Client(ros.ctx))
    r = cl.call('train', idempotent=False)
    assert r.success and json.loads(r.message)['workspace_targets'] == 4, r.message
    assert wait_for(lambda: any(p.get('done') for p in cl.progress), 120), cl.progress
    done = cl.progress[-1]
    scored = {p['radius']: p['J'] for p in cl.progress if p.get('support')}
    assert set(scored) == {0.0, 0.1, 0.3} and done['support_scores'] == {
        str(k): v for k, v in scored.items()}
    best = max(scored, key=scored.get)
    ds = files['ds']
    Z = normalise_states(ds.states)
    ref = XCSF(6, 6, node.model.config).fit(Z, ds.actions, iterations=1000, rng=3)
    np.testing.assert_array_equal(node.model.pop.view('W'), ref.pop.view('W'))
    q = workspace_targets(4, seed=2)
    for radius, J in scored.items():
        ref.support = None if radius == 0 else Support(Z, radius)
        assert J == closed_loop_J(ref, q, draws=1, seed=2, noise_std=0.02)
    if best == 0:
        assert node.model.support is None and done['support_radius'] is None
    else:
        assert node.model.support.radius == best == done['support_radius']
        np.testing.assert_array_equal(node.model.support.points, np.unique(Z, axis=0))
        node.set_parameters([Parameter('population_file', value=str(tmp_path / 'sup.npz'))])
        assert cl.call('save').success
        assert population_file.load(tmp_path / 'sup.npz').support.radius == best
    assert node.set_parameters([Parameter('support_radii', value=[-1.0])])[0].successful is False
    assert node.set_parameters([Parameter('support_radii', value=[0.0, 0.2])])[0].successful


def test_inprocess_missing_files(ros, files):
    ros.policy_node(population_file=str(files['dir'] / 'nope.npz'),
                    dataset_file=str(files['dir'] / 'nope_demos.npz'))
    cl = ros.add(Client(ros.ctx))
    info = cl.info()
    assert info['population'] is None and info['file_errors'] == 1
    r = cl.call('train', idempotent=False)
    assert not r.success and 'error' in json.loads(r.message)
    assert not cl.call('load').success
    cl.send_batch(batch_table(np.random.default_rng(2), np.arange(2), files['ds'].target_q))
    assert wait_for(lambda: cl.info()['no_population'] >= 1, 10)


def test_node_as_its_own_process(start_node, files):
    ros = Ros()
    try:
        proc = start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args',
                          '-p', f"population_file:={files['population']}")
        cl = ros.add(Client(ros.ctx))
        assert cl.srv['info'].wait_for_service(timeout_sec=30.0), proc.output()
        info = cl.info()
        assert info['population']['size'] == files['model'].pop.size, proc.output()
        tab = batch_table(np.random.default_rng(3), np.arange(4), files['ds'].target_q)
        assert wait_for(lambda: cl.pub_bs.get_subscription_count() > 0, 10)
        cl.send_batch(tab)
        assert wait_for(lambda: len(cl.batch) == 1, 20), proc.output()
        np.testing.assert_allclose(cl.batch[0][:, 2:],
                                   XCSFPolicy(files['model']).actions(tab[:, 2:8]), atol=1e-12)
        assert proc.alive()
    finally:
        ros.close()


def test_die_at_iteration_kills_the_process_at_that_iterations_first_states(start_node, files):
    """Fault injection (the experiment's kill setting): the node answers the states of the
    generations before, then SIGKILLs itself at the first states of iteration K, unanswered."""
    ros = Ros()
    try:
        proc = start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args',
                          '-p', f"population_file:={files['population']}",
                          '-p', 'use_generation:=true', '-p', 'die_at_iteration:=2')
        cl = ros.add(Client(ros.ctx))
        assert cl.srv['info'].wait_for_service(timeout_sec=30.0), proc.output()
        m, rng = files['model'], np.random.default_rng(4)
        assert wait_for(lambda: cl.pub_bs.get_subscription_count() > 0, 10)
        for it in (0, 1):                     # search iterations 1 and 2
            cl.pub_gen.publish(Generation(it, 2, np.array([1, 2]), m.get_theta(), 0.05)
                               .to_msg(Float64MultiArray))
            assert wait_for(lambda: cl.ready[-1:] == [it], 10), proc.output()
            cl.send_batch(batch_table(rng, np.arange(4), files['ds'].target_q))
            if it == 0:
                assert wait_for(lambda: len(cl.batch) == 1, 20), proc.output()
        assert wait_for(lambda: not proc.alive(), 20), proc.output()
        assert proc.proc.returncode == -9 and len(cl.batch) == 1
        assert 'fault injection: SIGKILL to this process at iteration 2' in proc.output()
    finally:
        ros.close()
