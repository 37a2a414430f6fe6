# pedigree workers on Kubernetes (docs/cluster.md): an indexed Job of worker
# pods, each a `pedigree worker` from the worker image (launch/image/), dialling
# the manager's Service with the run's worker credentials from a Secret.
#
# The manager runs where the run folder lives (`pedigree manager CONFIG
# --listen tls/0.0.0.0:7447`, or `pedigree evolve --workers 0`-style by hand);
# the Service below names it by address. Before applying:
#   kubectl create secret generic pedigree-worker-credentials \
#       --from-file=runs/quickstart/credentials/worker/
#   # set the manager's address in the EndpointSlice, the run's name in
#   # PEDIGREE_RUN, and your registry's image
#   kubectl apply -f launch/k8s/workers.yaml
#
# A killed or evicted pod is a lost lease: the manager re-queues its job and
# the Job starts the index again. When the run is complete every worker exits
# 0 and the Job completes. Checked here against Kubernetes' own schemas of
# these objects (kubernetes-validate --strict, tests/cluster.rs); no cluster
# runs where pedigree is developed.
apiVersion: v1
kind: Service
metadata:
  name: pedigree-manager
  labels:
    app.kubernetes.io/name: pedigree
    app.kubernetes.io/component: manager
spec:
  # No selector: the manager runs outside the cluster, at the address of
  # the EndpointSlice below. For a manager pod, give it the label
  # app.kubernetes.io/component=manager, add that selector and drop the slice.
  ports:
    - name: control
      protocol: TCP
      port: 7447
      targetPort: 7447
---
apiVersion: discovery.k8s.io/v1
kind: EndpointSlice
metadata:
  name: pedigree-manager-1
  labels:
    kubernetes.io/service-name: pedigree-manager
addressType: IPv4
ports:
  - name: control
    protocol: TCP
    port: 7447
endpoints:
  - addresses:
      - "10.0.0.10" # the manager's host
---
apiVersion: batch/v1
kind: Job
metadata:
  name: pedigree-workers
  labels:
    app.kubernetes.io/name: pedigree
    app.kubernetes.io/component: worker
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  # A lost worker is retried under its index; its job was re-queued already.
  backoffLimitPerIndex: 3
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pedigree
        app.kubernetes.io/component: worker
    spec:
      restartPolicy: Never
      # SIGTERM makes a worker give its job back to the manager first.
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: registry.example.org/pedigree-worker:latest
          env:
            - name: PEDIGREE_RUN
              value: quickstart
            - name: PEDIGREE_CONNECT
              value: tls/pedigree-manager:7447
            - name: PEDIGREE_CREDENTIALS
              value: /credentials
            - name: PEDIGREE_WORKER_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
              # A GPU learner (jobs.learner_device = "cuda" or "auto"):
              # nvidia.com/gpu: "1"
          volumeMounts:
            - name: credentials
              mountPath: /credentials
              readOnly: true
            - name: scratch
              mountPath: /tmp
      volumes:
        - name: credentials
          secret:
            secretName: pedigree-worker-credentials
            # The worker refuses a private key others can read.
            defaultMode: 0400
        - name: scratch
          emptyDir: {}
