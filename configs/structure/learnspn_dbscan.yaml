# LearnSPN with DBSCAN instance clustering. dbscan_eps: null takes the radius from the data at
# every node: the first of dbscan_quantiles (of the instances' distances to their
# dbscan_min_samples-th neighbour) that splits the node into two or more clusters.
name: learnspn_dbscan
clustering: dbscan
pvalue: 0.01
class_split: true
min_instances: 100
max_depth: null
smoothing: 1.0
# size control (docs/structure.md, "Network size at the data set's scale"): factorize nodes with
# fewer than max(min_instances, min_instances_fraction * n) rows; caps on the graph's edges and
# sum nodes (null: none; with a cap the largest pending nodes are split first)
min_instances_fraction: 0.0
max_edges: null
max_sum_nodes: null
dbscan_eps: null
dbscan_min_samples: 5
dbscan_quantiles: [0.5, 0.3, 0.15]
