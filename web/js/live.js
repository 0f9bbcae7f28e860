// Live robot state over the server's WebSocket (/api/ws, token as a subprotocol), with reconnect and a REST fallback;
// the same socket pushes the missions whose status or step changed ("missions" messages).
import { get, getToken, hooks } from "./api.js";

export class Live {
  constructor() {
    this.state = null;
    this.connected = false;
    this.listeners = new Set();
    this.missionListeners = new Set();
    this.ws = null;
    this._retry = 500;
    this._stopped = true;
  }

  on(fn) { this.listeners.add(fn); if (this.state) fn(this.state); return () => this.listeners.delete(fn); }

  /** ``fn(missions)`` for every pushed batch of changed missions (as GET /api/missions/{id}). */
  onMissions(fn) { this.missionListeners.add(fn); return () => this.missionListeners.delete(fn); }

  _emitMissions(list) {
    for (const fn of this.missionListeners) { try { fn(list); } catch (e) { console.error(e); } }
  }

  _emit() { for (const fn of this.listeners) { try { fn(this.state, this); } catch (e) { console.error(e); } } }

  start() {
    this._stopped = false;
    this._open();
  }

  stop() {
    this._stopped = true;
    if (this.ws) this.ws.close();
    this.ws = null;
  }

  _open() {
    if (this._stopped) return;
    const proto = location.protocol === "https:" ? "wss" : "ws";
    // The token goes in the subprotocol list, never in the URL (URLs end up in access logs); a
    // token with characters a subprotocol cannot carry is sent as the first message instead.
    const token = getToken();
    const asProtocol = /^[A-Za-z0-9!#$%&'*+.^_`|~-]+$/.test(token);
    const url = `${proto}://${location.host}/api/ws`;
    const ws = asProtocol ? new WebSocket(url, ["forklift.v1", `bearer.${token}`]) : new WebSocket(url);
    this.ws = ws;
    ws.onopen = () => {
      if (!asProtocol) ws.send(JSON.stringify({ type: "auth", token }));
      this.connected = true; this._retry = 500; this._emit();
    };
    ws.onmessage = (ev) => {
      try {
        const msg = JSON.parse(ev.data);
        if (msg.type === "state") { this.state = msg.state; this._emit(); }
        else if (msg.type === "missions") this._emitMissions(msg.missions);
      } catch (e) { console.error("bad live message", e); }
    };
    ws.onclose = (ev) => {
      this.connected = false;
      if (ev.code === 4401 && hooks.unauthorized) { hooks.unauthorized("the token is no longer valid"); return; }
      this._emit();
      if (this._stopped) return;
      setTimeout(() => this._open(), this._retry);
      this._retry = Math.min(this._retry * 2, 5000);
    };
  }

  /** One REST read of the state (used right after sign-in so the page fills before the socket). */
  async refresh() {
    try { this.state = await get("/api/robot/state?full=true"); this._emit(); } catch { /* socket will follow */ }
  }
}
