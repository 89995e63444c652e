"""Layers of a compiled SPN, one type per module, all in log space.

Every internal layer reads the node-major value buffer ``values`` of shape
``(num_columns, batch)`` (row ``c`` holds node ``c``'s log-values for the whole batch) and
computes its own nodes' rows, ``forward(values, semiring) -> (num_nodes, batch)``, with
``semiring`` one of :data:`spn_torch.semiring.SUM_PRODUCT` / ``MAX_PRODUCT``. Each layer names
what it is in ``layer.kind`` (``"categorical"``, ``"gaussian"``, ``"product"``, ``"sum"``).
"""

from spn_torch.layers.categorical import CategoricalLeafLayer
from spn_torch.layers.gaussian import GaussianLeafLayer
from spn_torch.layers.product import ProductLayer
from spn_torch.layers.sum import SumLayer

__all__ = ["CategoricalLeafLayer", "GaussianLeafLayer", "ProductLayer", "SumLayer"]
