"""The meshcat server, listening on 127.0.0.1 only and ending with its parent.

Run as a file by :func:`aerial_mobility.course.visualize.start_visualizer`:
``python -u meshcat_server.py --parent PID``. It is meshcat's own server
(``meshcat.servers.zmqserver``) with three changes:

- the web server listens on 127.0.0.1 (meshcat 0.3.2 binds the zmq socket to
  127.0.0.1 but lets tornado listen on every interface);
- a scene is replayed with its animations last (:func:`animations_last`);
- it exits when its parent ``PID`` is gone (checked every 0.5 s). On Linux the
  parent also sets a parent-death signal before this file runs; the check here
  covers the other systems and a parent that died before that signal was set.

It prints ``zmq_url=...`` and ``web_url=...`` (one line each) on stdout, then
sends stdout to /dev/null so that nothing it prints later can block on a full pipe.
"""
import os
import sys

HOST = "127.0.0.1"
PARENT_CHECK_MS = 500


def animations_last(tree):
    """The scene tree's nodes as meshcat's ``walk`` gives them, but every animation after
    all objects, properties and transforms.

    meshcat replays a scene (to a browser that connects, and in ``static_html``) node by
    node, the root first, and an animation is stored at the root: it would be bound
    before the objects it animates exist, to placeholders that the objects then replace.
    """
    from types import SimpleNamespace
    from meshcat.servers.tree import walk
    nodes = list(walk(tree))
    for node in nodes:
        yield SimpleNamespace(object=node.object, properties=node.properties,
                              transform=node.transform, animation=None)
    for node in nodes:
        if node.animation is not None:
            yield SimpleNamespace(object=None, properties=[], transform=None,
                                  animation=node.animation)


def main(argv):
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parent", type=int, required=True, help="exit when this PID is gone")
    args = parser.parse_args(argv)
    if os.getppid() != args.parent:           # the parent died before we got here
        return 1

    import tornado.ioloop
    from meshcat.servers import zmqserver

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen               # meshcat calls app.listen(port) without address
            app.listen = lambda port, **kwargs: listen(port, address=HOST, **kwargs)
            return app

    zmqserver.walk = animations_last
    bridge = LoopbackBridge(host=HOST)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}", flush=True)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())

    def check_parent():
        if os.getppid() != args.parent:
            os._exit(0)

    tornado.ioloop.PeriodicCallback(check_parent, PARENT_CHECK_MS).start()
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    # run as a file: its folder (the course package) must not shadow top-level modules
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != here]
    sys.exit(main(sys.argv[1:]))
