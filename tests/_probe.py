import contextlib
import os
import warnings


@contextlib.contextmanager
def probe():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    with open("/tmp/probe.txt", "a") as f:
        for w in caught:
            f.write(
                f"{os.environ.get('PYTEST_CURRENT_TEST')}|{w.category.__module__}.{w.category.__name__}|{str(w.message)[:100]}\n"
            )
