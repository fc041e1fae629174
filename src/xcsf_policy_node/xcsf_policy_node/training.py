"""~/train of the xcsf_policy node: learn a population from a QOPS demonstration file in
a thread (the numba learning loop releases the GIL), progress on xcsf_policy/progress.
With train_candidates > train_runs the runs are chosen by run_selection before the merge;
with several support_radii, the policy's demonstration support (support.py) is chosen after."""
from __future__ import annotations

import json
import threading
import time

from std_msgs.msg import String

from .continued import continued
from .merged_runs import fit_models, merge
from .params import train_config
from .policy import normalise_states
from .run_selection import (choose_support, closed_loop_J, greedy_selection, validation_targets,
                            workspace_targets)
from .xcsf import Progress


def start_training(node) -> dict:
    """Validate the dataset and start the thread; returns the service's JSON dict."""
    with node.lock:
        if node.training is not None:
            return {'error': 'training is already running'}
        node.training = {'iteration': 0}
    try:
        path = node.p['dataset_file']
        if not path:
            raise ValueError("parameter dataset_file is empty")
        from qops_node.dataset import load
        ds = load(path)
        X, Y = normalise_states(ds.states), ds.actions
        cfg = train_config(node.p)
        keep = int(node.p['train_runs'])
        runs = max(keep, int(node.p['train_candidates']))
        val_q = None if runs == keep else validation_targets(
            ds.target_xy, int(node.p['select_targets']), int(node.p['select_seed']))
        radii = [float(r) for r in node.p['support_radii']]
        sup_q = workspace_targets(int(node.p['support_targets']), int(node.p['select_seed'])) \
            if len(radii) > 1 else None
    except (OSError, ValueError) as e:
        node.training = None
        node.count['file_errors'] += 1
        node.get_logger().error(f"~/train: {e}")
        return {'error': str(e)}
    seed, every = int(node.p['train_seed']), int(node.p['progress_every'])
    seeds = [seed + r for r in range(runs)]
    episodes = {'draws': int(node.p['select_draws']), 'seed': int(node.p['select_seed']),
                'noise_std': float(node.p['select_noise_std'])}
    select = None if val_q is None else {
        'keep': keep, 'q_targets': val_q, 'finalists': int(node.p['select_finalists']),
        **episodes}
    support = {'radii': radii, 'q_targets': sup_q, **episodes}
    node.training = {'iteration': 0, 'iterations': cfg.iterations, 'dataset': path}
    node.train_thread = threading.Thread(target=_run, daemon=True,
                                         args=(node, X, Y, cfg, seeds, every, path, select,
                                               support))
    node.train_thread.start()
    return {'started': True, 'dataset': path, 'samples': len(X), 'iterations': cfg.iterations,
            'max_size': cfg.max_size, 'beta': cfg.beta, 'seed': seed, 'runs': len(seeds),
            **({} if select is None else {'keep': keep, 'validation_targets': len(val_q)}),
            'support_radii': radii,
            **({} if sup_q is None else {'workspace_targets': len(sup_q)})}


def _publish(node, d: dict) -> None:
    node.pub_progress.publish(String(data=json.dumps(d)))


def _progress(node, d: dict, t0: float, log: str) -> None:
    """Progress message d (with elapsed_s since t0) as node.training, published and logged."""
    d['elapsed_s'] = round(time.perf_counter() - t0, 3)
    node.training = d
    _publish(node, d)
    node.get_logger().info(log)


def _select(node, models, seeds, select, t0) -> tuple:
    """greedy_selection of the trained runs; (population, done-message fields)."""
    def on_score(idx: tuple, J: float) -> None:
        runs = [seeds[i] for i in idx]
        _progress(node, {'selecting': True, 'seeds': runs, 'J': J}, t0,
                  f"selection: seeds {runs} J {J:.3f} on {len(select['q_targets'])} "
                  f"validation targets")

    sel = greedy_selection(models, _score(select), select['keep'], on_score, select['finalists'])
    kept = sorted(sel.kept)
    model = merge([models[i] for i in kept])
    return model, {'kept_seeds': [seeds[i] for i in kept], 'selection_J': sel.score,
                   'candidates': len(seeds), 'scores': len(sel.scores)}


def _score(v: dict):
    """score(model): closed_loop_J on the validation episodes v."""
    return lambda model: closed_loop_J(model, v['q_targets'], draws=v['draws'], seed=v['seed'],
                                       noise_std=v['noise_std'])


def _support(node, model, X, support, t0) -> dict:
    """choose_support of the trained population; the done-message fields."""
    def on_score(r: float, J: float) -> None:
        _progress(node, {'support': True, 'radius': r, 'J': J}, t0,
                  f"support radius {r}: J {J:.3f} on {len(support['q_targets'])} "
                  f"workspace targets")
    scores = choose_support(model, X, support['radii'], _score(support), on_score)
    return {'support_scores': {str(r): J for r, J in scores.items()}} if scores else {}


def _run(node, X, Y, cfg, seeds, every, path, select, support) -> None:
    t0 = time.perf_counter()
    runs = len(seeds)

    def report(r: int, p: Progress) -> None:
        _progress(node, {'iteration': p.iteration, 'iterations': cfg.iterations,
                         'size': p.size, 'micro': p.micro, 'mean_error': p.mean_error,
                         'run': r + 1, 'runs': runs}, t0,
                  f"train run {r + 1}/{runs} {p.iteration}/{cfg.iterations}: {p.size} "
                  f"classifiers ({p.micro} micro), error {p.mean_error:.5f}")
    try:
        models = fit_models(X, Y, cfg, seeds, callback=report, report_every=every)
        if select is not None:
            model, chosen = _select(node, models, seeds, select, t0)
        else:
            model, chosen = merge(models), {}
        chosen.update(_support(node, model, X, support, t0))
        node._install(model, f"training on {path}")
        _publish(node, {'done': True, 'train_s': round(time.perf_counter() - t0, 3),
                        **chosen, **model.info()})
    except Exception as e:  # a failed training must not kill the node
        node.get_logger().error(f"training failed: {e!r}")
        _publish(node, {'error': repr(e)})
    finally:
        node.training = None


def start_learning(node) -> dict:
    """~/learn: the installed population keeps learning (continued) on dataset_file's
    demonstrations plus labels_file's labelled states (qops_node.labels, '' = none) for
    learn_iterations, seed learn_seed; done / error on xcsf_policy/progress, then the new
    population is installed. Returns the service's JSON dict."""
    with node.lock:
        if node.training is not None:
            return {'error': 'training is already running'}
        if node.model is None:
            return {'error': 'no population to continue: ~/load or ~/train first'}
        node.training = {'iteration': 0}
    try:
        from qops_node.dataset import load
        from qops_node.labels import load_labels
        import numpy as np
        S, A = [], []
        if node.p['dataset_file']:
            ds = load(node.p['dataset_file'])
            S.append(ds.states)
            A.append(ds.actions)
        if node.p['labels_file']:
            ls, la = load_labels(node.p['labels_file'])
            S.append(ls)
            A.append(la)
        if not S:
            raise ValueError("dataset_file and labels_file are both empty: nothing to learn")
        X, Y = normalise_states(np.concatenate(S)), np.concatenate(A)
    except (OSError, ValueError) as e:
        node.training = None
        node.count['file_errors'] += 1
        node.get_logger().error(f"~/learn: {e}")
        return {'error': str(e)}
    iters, seed = int(node.p['learn_iterations']), int(node.p['learn_seed'])
    model = node.model
    node.training = {'iteration': 0, 'iterations': iters, 'learning': True}
    node.train_thread = threading.Thread(target=_learn, daemon=True,
                                         args=(node, model, X, Y, iters, seed))
    node.train_thread.start()
    return {'started': True, 'samples': len(X), 'iterations': iters, 'seed': seed,
            'from_iteration': model.pop.time}


def _learn(node, model, X, Y, iters, seed) -> None:
    t0 = time.perf_counter()
    every = int(node.p['progress_every'])

    def report(p: Progress) -> None:
        _progress(node, {'iteration': p.iteration, 'iterations': model.pop.time + iters,
                         'size': p.size, 'micro': p.micro, 'mean_error': p.mean_error,
                         'learning': True}, t0,
                  f"learn {p.iteration - model.pop.time}/{iters}: {p.size} classifiers, "
                  f"error {p.mean_error:.5f}")
    try:
        new = continued(model, X, Y, iters, seed, callback=report, report_every=every)
        node._install(new, f"learning on {len(X)} samples")
        _publish(node, {'done': True, 'learning': True, 'samples': len(X),
                        'train_s': round(time.perf_counter() - t0, 3), **new.info()})
    except Exception as e:  # a failed learning must not kill the node
        node.get_logger().error(f"learning failed: {e!r}")
        _publish(node, {'error': repr(e)})
    finally:
        node.training = None
