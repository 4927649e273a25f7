"""The old home of the shared utilities, kept so that ``import tools`` and ``tools.X`` go on working.

tools.py was a grab-bag; its names now live in one module per concern, and new code imports
those modules:

- :mod:`configuration`: config loading and validation (``Config``, ``load_config``, ``read_blocks``,
  ``RANGES``, ``check_ranges``, ``parse_duration``, ``save_config``) and the one-line errors
  ``ConfigError`` and ``RunError``.
- :mod:`logs`: ``Logger`` (TensorBoard and ``metrics.jsonl``), ``MetricAccumulator``, ``Timer``,
  ``progress_bar``, ``RunEta``, ``format_duration``, ``encode_gif``.
- :mod:`storage`: atomic writes (``atomic_write_bytes``, ``atomic_torch_save``),
  ``remove_stale_temp_files``, ``is_disk_full``, ``LogdirLock`` and the done marker.
- :mod:`machine`: ``resolve_device``, seeds and RNG state, ``set_deterministic``, the machine record
  (``machine_record``, ``matmul_gflops``, ``copy_gbs``, ``append_machine_record``,
  ``read_machine_records``), memory (``keep_freed_memory``, ``resident_memory_bytes``,
  ``MemoryWatch``) and ``die_with_parent``.

The names below are the modules' own objects, so ``tools.ConfigError is configuration.ConfigError``.
Replacing one here (a test's ``monkeypatch.setattr(tools, ...)``) changes only this module: patch
the module that holds it.
"""

from configuration import (
    CONFIG_PATH,
    DURATION_FORMS,
    NULLABLE_TYPES,
    RANGES,
    WORD_OR_INT_KEYS,  # noqa: F401
    Config,
    ConfigError,
    RunError,
    check_ranges,
    load_config,
    parse_duration,
    read_blocks,
    save_config,
)
from logs import (
    Logger,
    MetricAccumulator,
    RunEta,
    Timer,
    encode_gif,
    format_duration,  # noqa: F401
    progress_bar,
)
from machine import (
    CUBLAS_WORKSPACE,
    MACHINE_RECORD,
    PARENT_PID_ENV,
    MemoryWatch,
    append_machine_record,  # noqa: F401
    copy_gbs,
    die_with_parent,
    keep_freed_memory,
    machine_record,
    matmul_gflops,
    read_machine_records,
    resident_memory_bytes,
    resolve_device,
    rng_state,
    set_deterministic,
    set_rng_state,
    set_seed,
)
from storage import (
    DONE_MARKER,
    LogdirLock,
    atomic_torch_save,
    atomic_write_bytes,
    is_disk_full,  # noqa: F401
    read_done_marker,
    remove_stale_temp_files,
    write_done_marker,
)
