"""Reading ONNX protobufs without importing the slow ``onnx`` package (cost: benchmarks/README.md).

The message classes are ``onnx/onnx_ml_pb2.py``'s, loaded on their own (so a model read here can be
handed to ``onnx`` later); the common tensor and attribute forms are decoded here, everything else is
delegated to ``onnx``, imported lazily, so no behaviour depends on which path ran.
"""

from __future__ import annotations

import importlib.util
import sys
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np

# TensorProto.DataType codes decoded here; any other code is delegated to ``onnx.helper``.
_DTYPES: dict[int, np.dtype] = {
    1: np.dtype("<f4"),  # FLOAT
    2: np.dtype("u1"),  # UINT8
    3: np.dtype("i1"),  # INT8
    4: np.dtype("<u2"),  # UINT16
    5: np.dtype("<i2"),  # INT16
    6: np.dtype("<i4"),  # INT32
    7: np.dtype("<i8"),  # INT64
    9: np.dtype("bool"),  # BOOL
    11: np.dtype("<f8"),  # DOUBLE
    12: np.dtype("<u4"),  # UINT32
    13: np.dtype("<u8"),  # UINT64
}
# Which repeated field holds a tensor's values when it has no raw_data (onnx.proto's comments).
_FIELDS = {1: "float_data", 11: "double_data", 7: "int64_data", 12: "uint64_data", 13: "uint64_data"}
_INT32_FIELD = {2, 3, 4, 5, 6, 9}  # stored widened in int32_data


@cache
def messages() -> ModuleType:
    """The ONNX protobuf module (``ModelProto``, ``NodeProto``...), without running ``onnx/__init__``."""
    if "onnx" in sys.modules:  # already paid for: use the package's own module
        return sys.modules["onnx"].onnx_ml_pb2
    try:
        spec = importlib.util.find_spec("onnx")
        assert spec is not None and spec.submodule_search_locations
        location = f"{list(spec.submodule_search_locations)[0]}/onnx_ml_pb2.py"
        module_spec = importlib.util.spec_from_file_location("onnx.onnx_ml_pb2", location)
        assert module_spec is not None and module_spec.loader is not None
        module = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(module)
        return module
    except Exception:  # an onnx layout this does not know: the package's own way
        import onnx

        return onnx.onnx_ml_pb2


def parse_model(data: bytes) -> Any:
    """A ``ModelProto`` from the file's bytes (no external data is loaded, as ``onnx.load_from_string``)."""
    return messages().ModelProto.FromString(data)


def np_dtype(elem_type: int) -> np.dtype:
    """The numpy dtype of an ONNX element type code; raises for types numpy cannot hold exactly."""
    if elem_type in _DTYPES:
        return _DTYPES[elem_type].newbyteorder("=")
    import onnx

    return np.dtype(onnx.helper.tensor_dtype_to_np_dtype(elem_type))


def to_array(tensor: Any) -> np.ndarray:
    """The value of a ``TensorProto`` (what ``onnx.numpy_helper.to_array`` returns)."""
    code = tensor.data_type
    plain = code in _DTYPES and tensor.data_location != 1 and not tensor.HasField("segment")
    if not plain:  # external data, float16, strings, ...: the onnx package's decoder
        from onnx import numpy_helper

        return numpy_helper.to_array(tensor)
    dtype, dims = _DTYPES[code], tuple(tensor.dims)
    if tensor.raw_data:
        flat = np.frombuffer(tensor.raw_data, dtype=dtype)
    elif code in _INT32_FIELD:
        flat = np.asarray(tensor.int32_data, dtype=np.int64).astype(dtype)
    else:
        flat = np.asarray(getattr(tensor, _FIELDS[code]), dtype=dtype)
    count = int(np.prod(dims, dtype=np.int64))
    if flat.size != count:
        raise ValueError(f"tensor {tensor.name!r} holds {flat.size} values for shape {list(dims)}")
    return flat.astype(dtype.newbyteorder("="), copy=True).reshape(dims)


_SCALAR_ATTRIBUTES = {1: "f", 2: "i", 3: "s", 4: "t"}  # FLOAT, INT, STRING, TENSOR
_LIST_ATTRIBUTES = {6: "floats", 7: "ints", 8: "strings"}  # FLOATS, INTS, STRINGS


def attribute_value(attribute: Any) -> Any:
    """The value of an ``AttributeProto`` (what ``onnx.helper.get_attribute_value`` returns)."""
    if attribute.type in _SCALAR_ATTRIBUTES:
        return getattr(attribute, _SCALAR_ATTRIBUTES[attribute.type])
    if attribute.type in _LIST_ATTRIBUTES:
        return list(getattr(attribute, _LIST_ATTRIBUTES[attribute.type]))
    import onnx  # graphs, sparse tensors, type protos, undefined: the package decides

    return onnx.helper.get_attribute_value(attribute)
