"""Writes the numpy pickle fixtures in pickles/: one file per numpy major version and pickle
protocol (2 to 5), each a dict of small arrays and scalars covering dtypes, byte orders,
C and Fortran order, 0-d and empty arrays. numpy 2 with protocol 5 writes arrays through
numpy._core.numeric._frombuffer with an in-band buffer; numpy 1.x through
numpy.core.numeric._frombuffer; protocols 2-4 through _reconstruct.

Run once with each numpy (both are on PyPI):
    python -m venv /tmp/np1 && /tmp/np1/bin/pip install numpy==1.26.4
    python -m venv /tmp/np2 && /tmp/np2/bin/pip install 'numpy>=2.2,<3'
    /tmp/np1/bin/python make_numpy_pickles.py ../pickles
    /tmp/np2/bin/python make_numpy_pickles.py ../pickles
Each run also writes expected-numpyN.json: every case's shape and its values in C order.
"""

import json
import pathlib
import pickle
import sys

import numpy as np


def cases():
    return {
        "f64_le": np.arange(6, dtype="<f8").reshape(2, 3) / 4,
        "f32_be": np.arange(6, dtype=">f4").reshape(2, 3) - 2.5,
        "i64_fortran": np.asfortranarray(np.arange(6, dtype="<i8").reshape(2, 3) * 3),
        "f64_fortran_be": np.asfortranarray(np.arange(12, dtype=">f8").reshape(3, 4) / 8),
        "u8": np.arange(5, dtype=np.uint8) * 50,
        "i16_be": np.array([-2, -1, 0, 1], dtype=">i2"),
        "i32": np.array([[-7, 8], [9, -10]], dtype=np.int32),
        "bool": np.array([True, False, True]),
        "zero_d": np.array(3.5),
        "empty": np.zeros((0, 7), dtype=np.float32),
        "scalar_f64": np.float64(2.25),
        "scalar_i32": np.int32(-7),
        "scalar_f32": np.float32(0.5),
        "list_of_arrays": [np.array([1.0, 2.0]), np.array([3.0])],
    }


def expected(value):
    if isinstance(value, list):
        return [expected(v) for v in value]
    array = np.asarray(value)
    return {
        "shape": list(array.shape),
        "values": [float(v) for v in np.ravel(array, order="C")],
        "scalar": not isinstance(value, np.ndarray),
    }


def main():
    out = pathlib.Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    major = np.__version__.split(".")[0]
    for protocol in (2, 3, 4, 5):
        path = out / f"numpy{major}_protocol{protocol}.pkl"
        path.write_bytes(pickle.dumps(cases(), protocol=protocol))
    table = {"numpy": np.__version__, "cases": {k: expected(v) for k, v in cases().items()}}
    (out / f"expected-numpy{major}.json").write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
