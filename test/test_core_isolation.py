"""The core layer must not import rclpy or mcap (it runs anywhere numpy/scipy do)."""
import subprocess
import sys
import textwrap


def test_core_imports_neither_rclpy_nor_mcap():
    code = textwrap.dedent('''
        import importlib, pkgutil, sys
        import satphase.core as core
        for info in pkgutil.iter_modules(core.__path__):
            importlib.import_module('satphase.core.' + info.name)
        banned = ('rclpy', 'mcap', 'mcap_ros2', 'rosbags')
        bad = sorted(m for m in sys.modules if m.split('.')[0] in banned)
        print(','.join(bad))
    ''')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '', f'satphase.core pulled in: {out.stdout.strip()}'
