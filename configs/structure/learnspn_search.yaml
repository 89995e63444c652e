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
kmeans_clusters: 2
search:
  min_instances: [25, 50, 100]
  pvalue: [0.01, 0.0001]
  kmeans_clusters: [2, 4]
