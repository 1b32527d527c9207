"""Comparing Arrow tables in tests: equal columns and rows, NaN equal to NaN."""
import numpy as np
import pyarrow as pa


def assert_same_rows(a: pa.Table, b: pa.Table, metadata: bool = False):
    """The same column names (and schemas with their metadata, if ``metadata``) and the same rows."""
    assert a.column_names == b.column_names
    if metadata:
        assert a.schema.equals(b.schema, check_metadata=True)
    for name in a.column_names:
        x, y = a.column(name), b.column(name)
        if pa.types.is_floating(x.type):
            np.testing.assert_array_equal(x.to_numpy(), y.to_numpy(), err_msg=name)
        else:
            assert x.to_pylist() == y.to_pylist(), name
