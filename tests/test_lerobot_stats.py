"""LeRobot's compute_stats without importing lerobot.datasets.utils, and the real module afterwards."""

import subprocess
import sys


def test_compute_stats_comes_without_torch_and_the_real_utils_module_after_it():
    probe = (
        "import sys\n"
        "from flywheel.lerobot_stats import compute_stats\n"
        "module = compute_stats()\n"
        "assert module.__name__ == 'lerobot.datasets.compute_stats' and callable(module.get_feature_stats)\n"
        "assert 'torch' not in sys.modules and 'lerobot.datasets.utils' not in sys.modules, sorted(sys.modules)\n"
        "import numpy as np\n"
        "stats = module.get_feature_stats(np.arange(12.0).reshape(6, 2), axis=0, keepdims=True)\n"
        "assert stats['max'].tolist() == [[10.0, 11.0]], stats\n"
        "import lerobot.datasets.utils as utils\n"  # a later import (LeRobotDataset, training) gets the real module
        "assert hasattr(utils, 'write_info') and utils.load_image_as_numpy.__module__ == 'lerobot.datasets.utils'\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        "assert compute_stats() is module\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_once_lerobot_is_loaded_the_ordinary_module_is_used():
    import lerobot.datasets.compute_stats as imported
    import lerobot.datasets.utils  # noqa: F401  (the test session has LeRobot loaded already)

    from flywheel.lerobot_stats import compute_stats

    assert compute_stats() is imported
