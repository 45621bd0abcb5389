name: categorize
