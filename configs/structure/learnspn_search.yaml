# LearnSPN (k-means) with its options chosen on the validation split: every combination of the
# `search` lists is learned and trained; the best validation accuracy (ties: CLL) is kept and
# metrics.json lists them all under structure_search.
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
kmeans_clusters: 2
search:
  min_instances: [25, 50, 100]
  pvalue: [0.01, 0.0001]
  kmeans_clusters: [2, 4]
