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
dbscan_eps: null
dbscan_min_samples: 5
dbscan_quantiles: [0.5, 0.3, 0.15]
