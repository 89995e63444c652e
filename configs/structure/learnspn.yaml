# LearnSPN with k-means (k=2) instance clustering and G-test variable splits.
# class_split: the root splits on the action first (one LearnSPN per class inside one joint
# graph); false gives the paper's plain joint LearnSPN with the class as one more column.
name: learnspn
clustering: kmeans
class_split: true
pvalue: 0.01
min_instances: 100
max_depth: null
smoothing: 1.0
# size control (docs/structure.md, "Network size at the data set's scale"): factorize nodes with
# fewer than max(min_instances, min_instances_fraction * n) rows; caps on the graph's edges and
# sum nodes (null: none; with a cap the largest pending nodes are split first)
min_instances_fraction: 0.0
max_edges: null
max_sum_nodes: null
