"""HAARN INT8 as an MLflow pyfunc: a DataFrame with the model's named input columns -> its named outputs,
computed by the integer-only reference (``pipeline.deploy.int8_reference``, bit-identical to the generated C).

Loading the registered ``haarn_int8`` model needs this package installed (``pip install`` the repository);
the C sources logged beside it need nothing but a C compiler."""
from __future__ import annotations

from typing import Sequence

import mlflow.pyfunc
import numpy as np
import pandas as pd

from pipeline.deploy.int8_reference import load_int8_reference


class HaarnInt8PyFunc(mlflow.pyfunc.PythonModel):
    def __init__(self, input_columns: Sequence[str], output_columns: Sequence[str]):
        self.input_columns = list(input_columns)
        self.output_columns = list(output_columns)
        self._ref = None

    def load_context(self, context):
        self._ref = load_int8_reference(context.artifacts["int8"])

    def predict(self, context, model_input, params=None):
        if self._ref is None:
            self.load_context(context)
        if isinstance(model_input, pd.DataFrame):
            missing = [c for c in self.input_columns if c not in model_input.columns]
            if missing:
                raise ValueError(f"haarn_int8: input columns {missing} missing (expects {self.input_columns})")
            x = model_input[self.input_columns].to_numpy(np.float32)
        else:
            x = np.asarray(model_input, np.float32)
        return pd.DataFrame(self._ref(x), columns=self.output_columns)
