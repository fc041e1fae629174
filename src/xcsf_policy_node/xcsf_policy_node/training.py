"""~/train of the xcsf_policy node: learn a population from a QOPS demonstration file in
a thread (the numba learning loop releases the GIL), progress on xcsf_policy/progress."""
from __future__ import annotations

import json
import threading
import time

from std_msgs.msg import String

from .merged_runs import fit_runs
from .params import train_config
from .policy import normalise_states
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
    except (OSError, ValueError) as e:
        node.training = None
        node.count['file_errors'] += 1
        node.get_logger().error(f"~/train: {e}")
        return {'error': str(e)}
    seed, every = int(node.p['train_seed']), int(node.p['progress_every'])
    seeds = [seed + r for r in range(int(node.p['train_runs']))]
    node.training = {'iteration': 0, 'iterations': cfg.iterations, 'dataset': path}
    node.train_thread = threading.Thread(target=_run, args=(node, X, Y, cfg, seeds, every, path),
                                         daemon=True)
    node.train_thread.start()
    return {'started': True, 'dataset': path, 'samples': len(X), 'iterations': cfg.iterations,
            'max_size': cfg.max_size, 'beta': cfg.beta, 'seed': seed, 'runs': len(seeds)}


def _publish(node, d: dict) -> None:
    node.pub_progress.publish(String(data=json.dumps(d)))


def _run(node, X, Y, cfg, seeds, every, path) -> None:
    t0 = time.perf_counter()
    runs = len(seeds)

    def report(r: int, p: Progress) -> None:
        d = {'iteration': p.iteration, 'iterations': cfg.iterations, 'size': p.size,
             'micro': p.micro, 'mean_error': p.mean_error, 'run': r + 1, 'runs': runs,
             'elapsed_s': round(time.perf_counter() - t0, 3)}
        node.training = d
        _publish(node, d)
        node.get_logger().info(f"train run {r + 1}/{runs} {p.iteration}/{cfg.iterations}: "
                               f"{p.size} classifiers ({p.micro} micro), error {p.mean_error:.5f}")
    try:
        model = fit_runs(X, Y, cfg, seeds, callback=report, report_every=every)
        node._install(model, f"training on {path}")
        _publish(node, {'done': True, 'train_s': round(time.perf_counter() - t0, 3),
                        **model.info()})
    except Exception as e:  # a failed training must not kill the node
        node.get_logger().error(f"training failed: {e!r}")
        _publish(node, {'error': repr(e)})
    finally:
        node.training = None
