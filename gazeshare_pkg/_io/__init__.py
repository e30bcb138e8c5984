"""Reading and writing files safely, for every layer of gazeshare.

``_strict``: the strict reader (bounded inputs, strict JSON numbers, one-line messages).
``_discipline``: the gates every value read passes (strict numbers, unique names, dtypes,
declared sizes, bounded quotes, third-party warnings folded into the error line).
``_atomic``: atomic writes (temp file or folder, then rename or exchange; sets of files
swapped in as one, which readers and writers finish after a kill).
``_lock``: the write lock of an output folder.
"""
from ._strict import (
    MAX_DEPTH as MAX_DEPTH,
    MAX_NUMBER_CHARS as MAX_NUMBER_CHARS,
    MAX_JSON_BYTES as MAX_JSON_BYTES,
    TEMP_MARK as TEMP_MARK,
    JOURNAL as JOURNAL,
    one_line as one_line,
    os_error_line as os_error_line,
    join as join,
    key_text as key_text,
    short as short,
    num_text as num_text,
    describe as describe,
    open_input as open_input,
    check_input as check_input,
    distinct_inputs as distinct_inputs,
    sha256_of as sha256_of,
    read_input_bytes as read_input_bytes,
    decode_utf8 as decode_utf8,
    read_input_text as read_input_text,
    NonFinite as NonFinite,
    JSONObject as JSONObject,
    parse_json as parse_json,
    read_json as read_json,
    Range as Range,
    ANY as ANY,
    POSITIVE as POSITIVE,
    NON_NEGATIVE as NON_NEGATIVE,
    Checker as Checker,
)
from ._discipline import (
    QUOTE_CHARS as QUOTE_CHARS,
    clip as clip,
    quote as quote,
    parse_number as parse_number,
    parse_integer as parse_integer,
    unique_names as unique_names,
    numeric_values as numeric_values,
    check_declared as check_declared,
    folded_warnings as folded_warnings,
    HeldWarnings as HeldWarnings,
    warning_text as warning_text,
)
from ._atomic import (
    UMASK as UMASK,
    RUN_STARTED as RUN_STARTED,
    BEFORE_RENAME as BEFORE_RENAME,
    OLD_MARK as OLD_MARK,
    finish_set as finish_set,
    replace_into as replace_into,
    output_set as output_set,
    commit_set as commit_set,
    hold_interrupt as hold_interrupt,
    is_temp_name as is_temp_name,
    sweep_stale as sweep_stale,
    temp_name as temp_name,
    new_temp_file as new_temp_file,
    new_temp_dir as new_temp_dir,
    atomic_path as atomic_path,
    atomic_write_bytes as atomic_write_bytes,
    atomic_write_text as atomic_write_text,
    fsync_dir as fsync_dir,
    swap_in_dir as swap_in_dir,
)
from ._lock import (
    LOCK as LOCK,
    BRIEF as BRIEF,
    FolderBusy as FolderBusy,
    holds_lock as holds_lock,
    holder_line as holder_line,
    lock_folder as lock_folder,
    unlock_folder as unlock_folder,
    unlock_all as unlock_all,
    folder_locked as folder_locked,
)
