ignore_warnings: false   # silence Python warnings (e.g. on a noisy cluster)
print_config: true       # print the resolved config tree at start-up (rich)
