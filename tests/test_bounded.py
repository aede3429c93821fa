"""The radius step's bounded minimiser takes scipy's steps (scipy.optimize stays off the run path)."""
import numpy as np
import pytest

from meshlab_arap_sphere.core.bounded import minimize_bounded

FUNCTIONS = [lambda x: (x - 0.3) ** 2, lambda x: np.cos(3 * x) + 0.1 * x,
             lambda x: abs(x - 0.11) + 0.01 * x * x, lambda x: np.exp(x) - 2 * x,
             lambda x: x, lambda x: -x]


@pytest.mark.parametrize("f", FUNCTIONS)
@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-0.4, 0.9), (0.0, 2.0), (np.log(0.67), np.log(1.5))])
def test_same_minimiser_as_scipy(f, bounds):
    optimize = pytest.importorskip("scipy.optimize")
    reference = optimize.minimize_scalar(f, bounds=bounds, method="bounded", options={"xatol": 2e-4})
    x, value = minimize_bounded(f, *bounds, xatol=2e-4)
    assert x == reference.x and value == reference.fun


def test_the_mapping_path_does_not_import_scipy_optimize():
    import subprocess
    import sys

    code = ("import sys\nimport numpy as np\n"
            "from meshlab_arap_sphere import parametrize\n"
            "from meshlab_arap_sphere.core.resample import icosphere\n"
            "V, F = icosphere(1)\nparametrize(V * [1.5, 1, 1], F, max_iterations=5)\n"
            "print('scipy.optimize' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"
