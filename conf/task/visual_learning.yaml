name: visual_learning
