"""BLAS runs on one thread once the solver is imported (issue 12: no oversubscription of
small batched linear algebra), set once for the process, never toggled per solve."""

import json
import subprocess
import sys


def test_importing_the_solver_pins_blas_to_one_thread():
    code = ("import numpy, json\n"
            "from threadpoolctl import threadpool_info\n"
            "before = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
            "import solver.solve\n"
            "after = [i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']\n"
            "print(json.dumps([before, after]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={"OPENBLAS_NUM_THREADS": "2", "PATH": "/usr/bin"})
    assert out.returncode == 0, out.stderr
    before, after = json.loads(out.stdout)
    assert after and all(n == 1 for n in after)
    assert before and max(before) == 2  # the test sees the pinning, not the environment's


def test_solve_does_not_change_the_blas_thread_count():
    from threadpoolctl import threadpool_limits

    from solver.joint_models import make_model
    from solver.solve import solve
    from solver.synthetic import make_trial

    tr = make_trial("hinge", n_frames=5)
    joint = make_model("hinge").calibrate(tr.model.kinematics, tr.x_true[:1])
    with threadpool_limits(limits=2, user_api="blas"):  # a caller's own choice stays
        solve(tr.model, joint, tr.markers)
        from threadpoolctl import threadpool_info

        assert all(i["num_threads"] == 2 for i in threadpool_info() if i["user_api"] == "blas")
