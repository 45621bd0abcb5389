# @package _global_
# A first look in a few minutes: 3 categories x 3 objects, fewer demonstrations and views,
# fewer EM restarts and alignment starts. `graspnet-affordance preset=quick`
data:
  synthetic:
    categories: [mug, hammer, spray_bottle]
    objects_per_category: 3
    samples_per_type: 120
    views_per_type: 10
protograsps:
  restarts: 12
  max_components: 6
categorize:
  n_starts: 12
  steps: 40
visual_learning:
  filtering:
    max_validation_images: 15
  learning:
    min_fragments: 2
evaluate:
  max_images: 40
