"""The suite's two codegens (tests/conftest.py): programs compile with XLA:CPU's loop
emitters, tests marked ``default_codegen`` with XLA's defaults, and no executable
compiled one way is reused the other way (else a bit-for-bit test would check the
wrong program, or the suite would silently compile slowly)."""

import jax
import jax.numpy as jnp
import pytest

import conftest

_SEEN = []


def _skip_unless_fast():
    if not conftest.FAST_COMPILE:
        pytest.skip("the suite compiles with XLA's defaults here (JAXDEM_TEST_CODEGEN=default, "
                    "or this jax lacks the compile-options hook)")


@pytest.fixture(scope="module")
def spy():
    """Record the options of every program compiled from here on in this module."""
    _skip_unless_fast()
    from jax._src import compiler

    wrapped = compiler.get_compile_options

    def recording(*args, **kwargs):
        options = wrapped(*args, **kwargs)
        _SEEN.append(dict(options.env_option_overrides))
        return options

    compiler.get_compile_options = recording
    yield _SEEN
    compiler.get_compile_options = wrapped


def _program(x):
    return jnp.sin(x) * 3.0 + 1.0


_JITTED = jax.jit(_program)
_X = jnp.linspace(0.0, 1.0, 7)


@pytest.fixture(scope="module")
def compiled_fast(spy):
    """_JITTED compiled once, before any test's own codegen applies (module scope)."""
    before = len(spy)
    jax.block_until_ready(_JITTED(_X))
    return spy[before:]


def test_a_program_compiles_with_the_loop_emitters(compiled_fast):
    assert len(compiled_fast) == 1
    assert compiled_fast[0].get("xla_cpu_use_fusion_emitters") is False


@pytest.mark.default_codegen
def test_a_marked_test_compiles_the_same_program_again_with_the_defaults(spy, compiled_fast):
    before = len(spy)
    jax.block_until_ready(_JITTED(_X))
    assert len(spy) == before + 1                      # not the fast executable
    assert "xla_cpu_use_fusion_emitters" not in spy[-1]


def test_the_fast_executable_is_reused_outside_a_marked_test(spy, compiled_fast):
    before = len(spy)
    jax.block_until_ready(_JITTED(_X))
    assert len(spy) == before
