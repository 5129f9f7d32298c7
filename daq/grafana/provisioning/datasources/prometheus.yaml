# Grafana datasource provisioning: the Prometheus that scrapes bpc-daqd.
# Copy to /etc/grafana/provisioning/datasources/ (or mount it there) and set
# the URL to your Prometheus. The dashboard picks its datasource through its
# `datasource` variable, so the name and uid here are free; `isDefault` makes
# it the variable's initial choice.
apiVersion: 1

datasources:
  - name: Prometheus (BPC)
    uid: bpc-prometheus
    type: prometheus
    access: proxy
    url: http://localhost:9090
    isDefault: true
    editable: true
    jsonData:
      # bpc-daqd is scraped every few seconds at most; match the scrape
      # interval so $__rate_interval covers at least four scrapes.
      timeInterval: 5s
      httpMethod: POST
