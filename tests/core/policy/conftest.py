import pytest


@pytest.fixture(autouse=True)
def _policy_tests_on_one_thread(one_thread):
    yield
