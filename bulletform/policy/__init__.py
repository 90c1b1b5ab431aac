"""The learned policy of paper Fig. 2 / Table 1: CNN encoder, aggregation GNN, MLP head."""

from bulletform.policy.aggregation_gnn import AggregationGNN
from bulletform.policy.cnn import OccupancyEncoder
from bulletform.policy.model import FormationPolicy, PolicyConfig

__all__ = ["AggregationGNN", "OccupancyEncoder", "FormationPolicy", "PolicyConfig"]
